// `voxeld eval-tracking`: KITTI tracking results scored as the official devkit scores them (CLEAR MOT), or as
// TrackEval does (HOTA, CLEAR, IDF1), or both. Shared by voxeld-core and the torch-free `voxeld` front.
#pragma once

#include <CLI/CLI.hpp>
#include <string>
#include <vector>

namespace voxeld::cli {

struct EvalTrackingArgs {
  std::string gt_dir;   // label_02: SSSS.txt a sequence
  std::string det_dir;  // results: SSSS.txt a sequence
  std::string seqmap;   // "SSSS empty FIRST LAST" lines; default GT_DIR/../evaluate_tracking.seqmap, else the labels
  std::vector<std::string> sequences;  // only these (default: every sequence of the seqmap)
  std::vector<std::string> classes = {"Car", "Pedestrian"};
  std::string protocol = "devkit";  // devkit | trackeval | both
  std::string json_out;
};

int run_eval_tracking(const EvalTrackingArgs& args);

inline CLI::App* add_eval_tracking_command(CLI::App& app, EvalTrackingArgs& a) {
  CLI::App* cmd = app.add_subcommand(
      "eval-tracking", "Score KITTI tracking results as the official devkit (CLEAR MOT) or TrackEval (HOTA) does");
  cmd->add_option("--gt", a.gt_dir, "Ground-truth label_02 directory (SSSS.txt a sequence)")->required();
  cmd->add_option("--det", a.det_dir, "Result directory (SSSS.txt a sequence, KITTI tracking format)")->required();
  cmd->add_option("--seqmap", a.seqmap,
                  "Seqmap file, 'SSSS empty FIRST LAST' a line (default: evaluate_tracking.seqmap beside --gt, "
                  "else every SSSS.txt of --gt up to its last labelled frame)");
  cmd->add_option("--sequences", a.sequences, "Only these sequences, e.g. 0012,0013")->delimiter(',');
  cmd->add_option("--classes", a.classes, "Classes to evaluate: Car, Pedestrian")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--protocol", a.protocol,
                  "devkit (the official KITTI tracking devkit's CLEAR MOT), trackeval (TrackEval's HOTA, CLEAR and "
                  "IDF1) or both")
      ->check(CLI::IsMember({"devkit", "trackeval", "both"}))
      ->capture_default_str();
  cmd->add_option("--json", a.json_out, "Write the figures (and each sequence's) as JSON");
  return cmd;
}

}  // namespace voxeld::cli
