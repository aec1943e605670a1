// The pickle machine that checks what a checkpoint's data.pkl declares before LibTorch reads it (io/torch_pickle.h),
// on its own: the input is a line of record sizes (the byte length of data/0, data/1, ... separated by spaces),
// then the pickle. Mutations reach the sizes, offsets, strides and element counts the pickle declares, and the
// sizes of the records they are checked against.
#include <cstdlib>
#include <string>
#include <vector>

#include "fuzz_support.h"
#include "io/torch_pickle.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view input = voxeld::fuzz::text_of(data, size);
  const size_t newline = input.find('\n');
  if (newline == std::string_view::npos || newline > 4096) return 0;
  std::vector<long long> sizes;
  const std::string line(input.substr(0, newline));
  for (const char* p = line.c_str(); *p != '\0';) {
    char* end = nullptr;
    const long long v = std::strtoll(p, &end, 10);
    if (end == p) break;
    sizes.push_back(v);
    p = end;
  }
  const auto record_bytes = [&](const std::string& key) -> int64_t {
    char* end = nullptr;
    const unsigned long k = std::strtoul(key.c_str(), &end, 10);
    if (key.empty() || *end != '\0' || k >= sizes.size()) return -1;
    return sizes[k];
  };
  return voxeld::fuzz::accept_or_reject(
      [&] { voxeld::read_tensor_declarations(input.substr(newline + 1), "fuzz", record_bytes); });
}
