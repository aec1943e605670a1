// voxeld-client track and streams: point clouds sent as the frames of a tracking stream (POST
// /v1/streams/{name}/frames), their detections printed with track ids and speeds, or written as KITTI tracking
// result lines; the server's streams listed, shown and deleted.
#pragma once

#include <CLI/CLI.hpp>
#include <string>
#include <vector>

#include "api.h"

namespace voxeld::client {

struct TrackArgs {
  std::vector<std::string> files;  // in order: the stream's frames
  std::string stream = "default";
  std::string calib;       // KITTI calib: camera boxes, 2D boxes (needed for --format kitti)
  std::string poses;       // KITTI poses.txt: one 3 x 4 line a file, in order
  double frame_rate = 10;  // Hz; frame N at N / rate seconds (N from the file name where it is a number)
  std::string ego_motion, association, format, out, model;
  int max_misses = -1, min_hits = -1;
  double birth_score = -1, min_score = -1, score_threshold = -1;
  bool keep = false;  // leave the stream on the server when done
};

CLI::App* add_track_command(CLI::App& app, TrackArgs& a);
int run_track(Api& api, const TrackArgs& a);

struct StreamsArgs {
  std::string show, remove;
  bool json = false;
};
CLI::App* add_streams_command(CLI::App& app, StreamsArgs& a);
int run_streams(Api& api, const StreamsArgs& a);

}  // namespace voxeld::client
