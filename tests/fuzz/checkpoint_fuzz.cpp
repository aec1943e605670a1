// A checkpoint's archive, as `voxeld detect --model` and POST /v1/models/load check it before LibTorch reads it
// (io/zip_archive.h: the central directory, every record's place, sizes, inflation and CRC-32; io/torch_pickle.h:
// what its pickles declare, and a pair's first model named by reference). The input is written as input.ckpt, so
// a pair naming "input.ckpt" names itself (the seed pair_by_reference.ckpt does). LibTorch's own reader is not
// fuzzed here: it only ever sees archives that passed this.
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <string>

#include "fuzz_support.h"
#include "io/torch_pickle.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::string dir = "/tmp/voxeld-fuzz-checkpoint-" + std::to_string(getpid());
  static const bool made = std::filesystem::create_directories(dir) || true;
  (void)made;
  const std::string path = dir + "/input.ckpt";
  FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr) return 0;
  const bool written = std::fwrite(data, 1, size, f) == size;
  std::fclose(f);
  if (!written) return 0;
  return voxeld::fuzz::accept_or_reject([&] {
    const voxeld::CheckpointArchive archive = voxeld::verify_checkpoint_archive(path);
    voxeld::CheckpointArchive first;
    voxeld::first_member_file(path, archive, &first);
  });
}
