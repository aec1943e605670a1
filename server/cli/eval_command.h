// `voxeld eval`: its arguments, options and run, shared by voxeld-core (server/main.cpp) and the `voxeld` front
// (server/front.cpp), which runs it without LibTorch, PCL or OpenCV loaded.
#pragma once

#include <CLI/CLI.hpp>
#include <string>
#include <vector>

#include "eval/kitti_eval.h"

namespace voxeld::cli {

struct EvalArgs {
  std::vector<std::string> gt_dirs;   // KITTI label_2 directories, scored as one set
  std::vector<std::string> det_dirs;  // KITTI result files (label format + score): one, or one a --gt in order
  std::vector<std::string> frames;    // ImageSets files, one a --gt in order; none = every ground-truth frame
  std::vector<std::string> classes = {"Car", "Pedestrian", "Cyclist"};
  std::string json_out;              // write the JSON report here
  std::string plots_dir;             // write precision-recall and per-frame IoU PNGs here
  eval::BootstrapOptions bootstrap;  // samples > 0: every AP with its interval
};

// eval::write_plots (eval/eval_plots.h), or null where the image libraries are not linked: --plots is refused.
using PlotWriter = std::vector<std::string> (*)(const std::string& dir, const std::vector<eval::EvalResult>& results,
                                                const eval::PerFrameIou& iou);
int run_eval(const EvalArgs& args, PlotWriter write_plots);

inline CLI::App* add_eval_command(CLI::App& app, EvalArgs& eval) {
  CLI::App* cmd = app.add_subcommand("eval", "Score KITTI result files against labels as the official devkit");
  cmd->add_option("--gt", eval.gt_dirs, "Ground-truth label_2 directory (repeat to score several trees as one)")
      ->required();
  cmd->add_option("--det", eval.det_dirs,
                  "Result directory (one NNNNNN.txt a frame, 16 fields): one for every --gt, or one a --gt in order "
                  "(trees whose frame ids collide)")
      ->required();
  cmd->add_option("--frames", eval.frames,
                  "ImageSets file of frame ids, or all, one a --gt in order (default: every ground-truth frame)");
  cmd->add_option("--classes", eval.classes, "Classes to evaluate")->delimiter(',')->capture_default_str();
  cmd->add_option("--json", eval.json_out, "Write the full report (AP11, AP40, curves) as JSON");
  cmd->add_option("--plots", eval.plots_dir, "Write precision-recall and per-frame IoU PNGs here");
  cmd->add_option("--bootstrap", eval.bootstrap.samples,
                  "Resample the frames this many times (with replacement): every AP with its interval");
  cmd->add_option("--bootstrap-level", eval.bootstrap.level, "The interval's central share of the samples")
      ->capture_default_str();
  cmd->add_option("--bootstrap-seed", eval.bootstrap.seed, "Seed of the samples")->capture_default_str();
  return cmd;
}

}  // namespace voxeld::cli
