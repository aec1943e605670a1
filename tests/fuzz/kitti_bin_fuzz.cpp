// KITTI .bin (float32 x, y, z, reflectance records) from memory, as uploads are read, under a point limit.
#include "fuzz_support.h"
#include "io/point_cloud.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return voxeld::fuzz::accept_or_reject(
      [&] { voxeld::check_finite(voxeld::parse_kitti_bin(data, size, "fuzz.bin", 100000), "fuzz.bin"); });
}
