// Multi-object tracking of 3D detections, scan to scan (AB3DMOT's recipe: a 3D Kalman filter a track and an
// optimal assignment a scan, per class; the gate on the Mahalanobis distance as in Chiu et al.'s probabilistic
// tracker). Torch-free: it takes detections, from the served detector or from result files.
//
// A track's state, in the world frame when poses are given (else the sensor's):
//   [x, y, z, heading, l, w, h, vx, vy, vz, yaw_rate]  (11)
// under constant velocity (and constant yaw rate); the box's size is a slow random walk. A detection measures
// [x, y, z, heading, l, w, h]; its heading is taken modulo pi nearest the track's (a detector's heading may flip).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <optional>
#include <string>
#include <vector>

#include "detector/detection.h"

namespace voxeld {

struct TrackerOptions {
  // How a track and a detection are compared: "mahalanobis" (the Kalman filter's innovation, gated at
  // max_mahalanobis: chi-square, 7 degrees of freedom), "iou" (3D IoU of the predicted box, at least min_iou) or
  // "distance" (ground-plane centre distance of the predicted box, at most max_distance metres); "none" matches
  // nothing (every detection its own track: the baseline trackers are measured against).
  std::string association = "mahalanobis";
  double max_mahalanobis = 18.48;  // chi2(7) at 0.99
  double min_iou = 0.01;
  double max_distance = 2.0;
  // Birth and death: a detection below min_score is left out; an unmatched one at birth_score or more starts a
  // track; a track unmatched for more than max_misses scans ends; hits >= min_hits confirms a track. birth_score is
  // where the served detector's cars on the 18 real-val frames score best MODA (tests/bench/tracking_birth_score.sh:
  // 0.7, not measured on the drive tracking is reported on); min_score, lower, lets a track go on through a scan
  // where its car scores less (fixed at 0.5 before any tracking run); max_misses and min_hits are AB3DMOT's
  // max_age 2 and, since every scan's answer carries its ids, 1.
  double min_score = 0.5;
  double birth_score = 0.7;
  int max_misses = 2;
  int min_hits = 1;
  double default_dt = 0.1;   // seconds between scans without timestamps (KITTI's 10 Hz)
  size_t max_tracks = 1024;  // live tracks at most (the weakest unconfirmed go first)
  // Noise, standard deviations: the detector's box (metres, radians) and the motion's (m/s^2, rad/s^2).
  double measurement_position = 0.3, measurement_height = 0.2, measurement_heading = 0.3, measurement_size = 0.2;
  double acceleration = 3.0, yaw_acceleration = 1.0, size_drift = 0.05;
  double initial_speed = 10.0, initial_yaw_rate = 1.0;  // of a new track's unknown velocity

  void validate() const;  // throws InvalidInput naming the option
};

struct Track {
  int id = 0;
  int class_index = 0;
  std::string label;
  Eigen::Matrix<double, 11, 1> state;  // see above, world (or sensor) frame
  Eigen::Matrix<double, 11, 11> covariance;
  int age = 0;      // scans since birth (1 at birth)
  int hits = 0;     // scans matched
  int misses = 0;   // scans since the last match
  float score = 0;  // mean score of the detections matched
  bool confirmed = false;
};

// A detection as the tracker answers it: the track it belongs to (none below min_score or birth_score).
struct TrackedDetection {
  Detection detection;
  int track_id = -1;                                   // -1: not tracked
  Eigen::Vector3d velocity = Eigen::Vector3d::Zero();  // m/s, in the scan's LiDAR frame
  int age = 0, hits = 0;
  bool confirmed = false;
};

class Tracker {
 public:
  explicit Tracker(TrackerOptions options = {});

  // One scan's detections (LiDAR frame). timestamp: seconds (increasing; without it default_dt is the step).
  // pose: the scan's LiDAR frame -> a fixed world frame (without it, motion is relative to the sensor).
  std::vector<TrackedDetection> update(const std::vector<Detection>& detections,
                                       std::optional<double> timestamp = std::nullopt,
                                       const std::optional<Eigen::Isometry3d>& pose = std::nullopt);

  const std::vector<Track>& tracks() const { return tracks_; }
  const TrackerOptions& options() const { return options_; }
  long scans() const { return scans_; }
  std::optional<double> last_timestamp() const { return last_timestamp_; }
  size_t state_bytes() const;  // what the tracker holds, for the server's bounds

 private:
  void predict(double dt);
  std::vector<std::pair<int, int>> associate(const std::vector<Detection>& dets, const std::vector<int>& usable,
                                             const Eigen::Isometry3d& to_world) const;
  void update_track(Track& t, const Detection& d, const Eigen::Isometry3d& to_world);
  Track new_track(const Detection& d, const Eigen::Isometry3d& to_world);

  TrackerOptions options_;
  std::vector<Track> tracks_;
  int next_id_ = 0;
  long scans_ = 0;
  std::optional<double> last_timestamp_;
};

// A track's box in a scan's LiDAR frame (the inverse of `pose`).
Box3D track_box(const Track& t, const Eigen::Isometry3d& pose = Eigen::Isometry3d::Identity());

}  // namespace voxeld
