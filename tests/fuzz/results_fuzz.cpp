// KITTI result lines (16 fields: a label line and its score), as `voxeld eval` and eval jobs read them.
#include "fuzz_support.h"
#include "kitti/label.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return voxeld::fuzz::accept_or_reject([&] {
    const auto objects =
        voxeld::parse_labels(voxeld::fuzz::text_of(data, size), "fuzz.txt", voxeld::LabelFile::Results);
    voxeld::parse_labels(voxeld::format_results(objects), "formatted.txt", voxeld::LabelFile::Results);
  });
}
