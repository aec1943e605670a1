// `voxeld track`: the detector and the tracker over KITTI tracking sequences (training/velodyne/SSSS/NNNNNN.bin,
// training/calib/SSSS.txt), writing DIR/SSSS.txt in KITTI's tracking result format; `voxeld eval-tracking` scores
// them. The tracker's options are shared with the server's streams (tracker_options_from).
#pragma once

#include <CLI/CLI.hpp>
#include <string>
#include <vector>

#include "track/tracker.h"

namespace voxeld::cli {

struct TrackArgs {
  std::string model;  // default: the served default (http::default_model_path)
  std::string data_root;
  std::string split = "training";
  std::vector<std::string> sequences;  // default: every sequence of the split
  std::string out_dir;
  std::string ego_motion = "none";  // none | icp (consecutive scans registered, geometry/registration.h)
  double frame_rate = 10;           // Hz: frame N is at N / frame_rate seconds
  double score_threshold = -1;      // the detector's (< 0: the model's)
  bool all_tracks = false;          // write unconfirmed tracks' boxes too
  TrackerOptions tracker;
  int threads = 2;
  std::string progress_file;
};

int run_track(const TrackArgs& args);

// The tracker's options as flags (the same names as the streams API's fields).
inline void add_tracker_options(CLI::App* cmd, TrackerOptions& t) {
  cmd->add_option("--association", t.association, "mahalanobis, iou, distance or none (every detection its own track)")
      ->capture_default_str();
  cmd->add_option("--max-misses", t.max_misses, "Scans a track may go unmatched before it ends")->capture_default_str();
  cmd->add_option("--min-hits", t.min_hits, "Matches that confirm a track")->capture_default_str();
  cmd->add_option("--birth-score", t.birth_score, "Least score of a detection that starts a track")
      ->capture_default_str();
  cmd->add_option("--min-score", t.min_score, "Detections scoring less are not tracked")->capture_default_str();
}

inline CLI::App* add_track_command(CLI::App& app, TrackArgs& a) {
  CLI::App* cmd = app.add_subcommand(
      "track", "Detect and track objects through KITTI tracking sequences, writing KITTI tracking result files");
  cmd->add_option("--model", a.model, "Checkpoint (default: the served default)");
  cmd->add_option("--data", a.data_root, "KITTI tracking root (SPLIT/velodyne/SSSS/, SPLIT/calib/SSSS.txt)")
      ->required();
  cmd->add_option("--split", a.split, "training or testing")->capture_default_str();
  cmd->add_option("--sequences", a.sequences, "Sequences, e.g. 0000,0001 (default: all)")->delimiter(',');
  cmd->add_option("--out", a.out_dir, "Directory for SSSS.txt result files")->required();
  cmd->add_option("--ego-motion", a.ego_motion,
                  "none (motion relative to the sensor) or icp (each scan registered onto the one before)")
      ->check(CLI::IsMember({"none", "icp"}))
      ->capture_default_str();
  cmd->add_option("--frame-rate", a.frame_rate, "Scans a second (frame N at N / rate seconds)")->capture_default_str();
  cmd->add_option("--score-threshold", a.score_threshold, "The detector's score threshold (default: the model's)");
  cmd->add_flag("--all-tracks", a.all_tracks, "Write the boxes of unconfirmed tracks too");
  add_tracker_options(cmd, a.tracker);
  cmd->add_option("--threads", a.threads, "Compute threads")->capture_default_str();
  cmd->add_option("--progress-file", a.progress_file, "Keep JSON progress in this file (server jobs)");
  return cmd;
}

}  // namespace voxeld::cli
