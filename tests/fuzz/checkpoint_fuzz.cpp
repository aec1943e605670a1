// A checkpoint's archive, as `voxeld detect --model` and POST /v1/models/load check it before LibTorch reads it
// (io/zip_archive.h: the central directory, every record's place, sizes, inflation and CRC-32; io/torch_pickle.h:
// what its pickles declare). LibTorch's own reader is not fuzzed here: it only ever sees archives that passed this.
#include <unistd.h>

#include <cstdio>
#include <string>

#include "fuzz_support.h"
#include "io/torch_pickle.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::string path = "/tmp/voxeld-fuzz-checkpoint-" + std::to_string(getpid()) + ".ckpt";
  FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr) return 0;
  const bool written = std::fwrite(data, 1, size, f) == size;
  std::fclose(f);
  if (!written) return 0;
  return voxeld::fuzz::accept_or_reject([&] { voxeld::verify_checkpoint_archive(path); });
}
