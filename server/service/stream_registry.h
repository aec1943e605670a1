// The tracking streams the server holds: a named sequence of scans, each stream its own tracker (model/track),
// frames applied one at a time in the order they take the stream, created by their first frame, dropped when idle
// past a limit, their number bounded (and each one's tracks by the tracker's max_tracks). Ego-motion by ICP keeps
// the previous scan, whose bytes are reserved against the server's memory budget while it is held.
#pragma once

#include <Eigen/Geometry>
#include <chrono>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "io/point_cloud.h"
#include "service/memory_budget.h"
#include "service/stream_options.h"

namespace voxeld::service {

struct Stream {
  std::string name;
  StreamOptions options;
  Tracker tracker;
  std::timed_mutex frames;  // held while a frame is detected and tracked: one at a time
  long frame_count = 0;
  std::string model;  // the served model of its last frame
  std::chrono::steady_clock::time_point last_used;
  // ICP ego-motion: the previous scan (its bytes reserved), the pose so far and the last step.
  PointCloud previous;
  MemoryBudget::Reservation previous_held;
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity(), step = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d last_pose = Eigen::Isometry3d::Identity();  // of the last frame (what GET reads boxes in)
  long registration_failures = 0;                               // scans ICP could not register (the last step was kept)

  Stream(std::string n, StreamOptions o) : name(std::move(n)), options(std::move(o)), tracker(options.tracker) {}
};

struct StreamSummary {
  std::string name;
  StreamOptions options;
  long frames = 0;
  size_t tracks = 0;
  double idle_seconds = 0;
  std::string model;
  size_t state_bytes = 0;
  long registration_failures = 0;
};

class StreamRegistry {
 public:
  StreamRegistry(size_t max_streams, double idle_seconds);

  // The stream named `name`, created with `options` where it does not exist. Throws ApiError: 409 where it exists
  // with other options, 503 where max_streams are open.
  std::shared_ptr<Stream> open(const std::string& name, const StreamOptions& options);
  std::shared_ptr<Stream> find(const std::string& name);  // null where there is none
  bool remove(const std::string& name);
  std::vector<StreamSummary> list();
  StreamSummary summary(Stream& s);

  size_t max_streams() const { return max_streams_; }
  double idle_seconds() const { return idle_seconds_; }
  size_t size();

 private:
  void drop_idle();  // with mutex_ held

  const size_t max_streams_;
  const double idle_seconds_;
  std::mutex mutex_;
  std::map<std::string, std::shared_ptr<Stream>> streams_;
};

}  // namespace voxeld::service
