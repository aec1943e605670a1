// Detector config text (key = value lines, `voxeld train --config FILE`, a train job's config), validated.
#include "detector/config.h"
#include "fuzz_support.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return voxeld::fuzz::accept_or_reject([&] {
    const auto config = voxeld::parse_config(std::string(voxeld::fuzz::text_of(data, size)), "fuzz.cfg");
    voxeld::parse_config(voxeld::format_config(config), "formatted.cfg");
  });
}
