#include <cstdio>
#include <filesystem>

#include "cli/commands.h"
#include "common/error.h"
#include "net/detector.h"

namespace voxeld::cli {

int run_export(const ExportArgs& args) {
  CheckpointMeta meta;
  const auto detector = Detector::load(args.model, &meta);
  detector->save(args.out, meta, /*half_weights=*/true);
  std::printf("wrote %s: %lld parameters as float16, %.1f MB (from %.1f MB)\n", args.out.c_str(),
              static_cast<long long>(detector->parameter_count()), std::filesystem::file_size(args.out) / 1e6,
              std::filesystem::file_size(args.model) / 1e6);
  return 0;
}

}  // namespace voxeld::cli
