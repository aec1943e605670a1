// KITTI calib files (P0-P3, R0_rect, Tr_velo_to_cam, ...), as a request's calib part is read.
#include "fuzz_support.h"
#include "kitti/calib.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return voxeld::fuzz::accept_or_reject([&] {
    const auto calib = voxeld::parse_calibration(voxeld::fuzz::text_of(data, size), "fuzz.txt");
    voxeld::parse_calibration(voxeld::format_calibration(calib), "formatted.txt");
  });
}
