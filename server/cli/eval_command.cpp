#include <chrono>
#include <cstdio>

#include "cli/eval_command.h"
#include "common/error.h"
#include "common/text.h"
#include "eval/eval_report.h"
#include "format/eval_json.h"
#include "kitti/dataset.h"

namespace voxeld::cli {

int run_eval(const EvalArgs& args, PlotWriter write_plots) {
  const auto start = std::chrono::steady_clock::now();
  if (!args.plots_dir.empty() && write_plots == nullptr)
    throw invalid_input("eval: --plots needs voxeld-core (this build has no image libraries)");
  if (!args.frames.empty() && args.frames.size() != args.gt_dirs.size())
    throw invalid_input("eval: " + std::to_string(args.gt_dirs.size()) +
                        " --gt directories need as many --frames files (" + std::to_string(args.frames.size()) +
                        " given), or none");
  if (args.det_dirs.size() != 1 && args.det_dirs.size() != args.gt_dirs.size())
    throw invalid_input("eval: " + std::to_string(args.gt_dirs.size()) +
                        " --gt directories need one --det for all or one each (" +
                        std::to_string(args.det_dirs.size()) + " given)");
  const bool paired = args.det_dirs.size() > 1;
  std::vector<eval::GroundTruthSet> sets;
  for (size_t i = 0; i < args.gt_dirs.size(); ++i) {
    eval::GroundTruthSet set{args.gt_dirs[i], {}, paired ? args.det_dirs[i] : ""};
    if (!args.frames.empty() && args.frames[i] != "all") {
      set.frame_ids = read_image_set(args.frames[i]);
      if (set.frame_ids.empty()) throw invalid_input(args.frames[i] + ": lists no frames");
    }
    sets.push_back(std::move(set));
  }
  const eval::LoadedEval loaded = eval::load_eval_frames(sets, paired ? "" : args.det_dirs[0]);
  const auto read = std::chrono::steady_clock::now();
  if (!loaded.missing_results.empty()) {
    std::printf("note: %zu ground-truth frames have no result file and count as frames without detections:",
                loaded.missing_results.size());
    for (size_t i = 0; i < loaded.missing_results.size() && i < 20; ++i) {
      std::printf(" %s", loaded.missing_results[i].c_str());
    }
    std::printf("%s\n", loaded.missing_results.size() > 20 ? " ..." : "");
  }
  const std::vector<eval::EvalResult> results = eval::evaluate(
      loaded.frames, {eval::OverlapSet::strict(args.classes), eval::OverlapSet::lenient(args.classes)}, args.bootstrap);
  const eval::PerFrameIou iou = eval::per_frame_car_iou(loaded.frames);
  const auto scored = std::chrono::steady_clock::now();
  for (const auto& r : results) std::printf("%s\n", eval::format_table(r).c_str());
  std::printf("%s", eval::format_per_frame_iou(iou).c_str());

  if (!args.json_out.empty()) {
    text::write_file_atomic(args.json_out, format::eval_json(results, iou, loaded.missing_results).dump(2) + "\n");
    std::printf("JSON: %s\n", args.json_out.c_str());
  }
  if (!args.plots_dir.empty()) {
    const auto written = write_plots(args.plots_dir, results, iou);
    std::printf("plots: %zu PNGs in %s\n", written.size(), args.plots_dir.c_str());
  }
  auto seconds = [](auto from, auto to) { return std::chrono::duration<double>(to - from).count(); };
  const auto end = std::chrono::steady_clock::now();
  std::printf("evaluated %zu frames in %.2f s (reading %.2f s, scoring %.2f s, report %.2f s)\n", loaded.frames.size(),
              seconds(start, end), seconds(start, read), seconds(read, scored), seconds(scored, end));
  return 0;
}

}  // namespace voxeld::cli
