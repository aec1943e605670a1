// KITTI label_2 files (15 fields a line).
#include "fuzz_support.h"
#include "kitti/label.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return voxeld::fuzz::accept_or_reject([&] {
    const auto objects = voxeld::parse_labels(voxeld::fuzz::text_of(data, size), "fuzz.txt", voxeld::LabelFile::Labels);
    // What was read is written back and read again without an error.
    voxeld::parse_labels(voxeld::format_labels(objects), "formatted.txt", voxeld::LabelFile::Labels);
  });
}
