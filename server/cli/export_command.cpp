#include <cstdio>
#include <filesystem>

#include "cli/commands.h"
#include "common/error.h"
#include "net/detector.h"

namespace voxeld::cli {

int run_export(const ExportArgs& args) {
  if (args.models.empty() || args.models.size() > 2)
    throw invalid_input("export takes one --model, or two for an ensemble (" + std::to_string(args.models.size()) +
                        " given)");
  CheckpointMeta meta;
  auto detector = Detector::load(args.models[0], &meta);
  double in_bytes = static_cast<double>(std::filesystem::file_size(args.models[0]));
  if (args.models.size() == 2) {
    CheckpointMeta second;
    detector = Detector::ensemble(std::move(detector), Detector::load(args.models[1], &second));
    meta.notes = "ensemble of two models, their boxes fused.\n\nfirst model:\n" + meta.notes + "\n\nsecond model:\n" +
                 second.notes;
    in_bytes += static_cast<double>(std::filesystem::file_size(args.models[1]));
  }
  if (args.first_by_reference && args.models.size() != 2)
    throw invalid_input("--first-by-reference names the first of two --model");
  detector->save(args.out, meta, /*half_weights=*/true, args.first_by_reference ? args.models[0] : "");
  std::printf("wrote %s: %lld parameters as float16%s, %.1f MB (from %.1f MB)\n", args.out.c_str(),
              static_cast<long long>(detector->parameter_count()), args.models.size() == 2 ? " (two models)" : "",
              std::filesystem::file_size(args.out) / 1e6, in_bytes / 1e6);
  return 0;
}

}  // namespace voxeld::cli
