// PCD clouds (PCL's reader, behind voxeld's header checks), from memory as uploads are read.
#include "fuzz_support.h"
#include "io/point_cloud.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return voxeld::fuzz::accept_or_reject([&] { voxeld::parse_point_cloud(data, size, "pcd", "fuzz.pcd", 100000); });
}
