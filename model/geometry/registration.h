// Ego-motion between LiDAR scans of one drive: the rigid motion that lays one scan onto another (PCL's ICP), and
// the poses of a sequence chained from consecutive pairs. For temporally consistent self-training
// (detector/results.h: temporal_pseudo_labels).
#pragma once

#include <Eigen/Geometry>
#include <functional>
#include <vector>

#include "io/point_cloud.h"

namespace voxeld {

struct ScanRegistration {
  Eigen::Isometry3d motion = Eigen::Isometry3d::Identity();  // moving scan's frame -> fixed scan's frame
  double fitness = 0;                                        // mean squared distance of the matched points, m^2
  bool converged = false;
};

struct RegistrationOptions {
  // Metres: the moving scan thinned to one point a voxel (PCL's VoxelGrid), the fixed one to a finer grid. A grid
  // is fixed in its own scan's frame, so a coarse one on the fixed scan snaps its surfaces to where the sensor was
  // and draws the estimate towards no motion.
  double voxel = 0.4, fixed_voxel = 0.1;
  double min_range = 3.0;     // metres: nearer points are left out (the ego vehicle's own returns move with it)
  double max_distance = 1.0;  // metres: the farthest a point's match may lie
  double max_range = 60;      // metres: points beyond are left out (sparse, and far from any label)
  // Metres in the sensor's frame: lower points are left out. The ground's scan rings lie at fixed ranges from the
  // sensor and move with it, so left in they hold the estimate near no motion at all (drive 0052: 2 m over 78 scans
  // where its parked cars say about 8).
  double min_height = -1.3;
  int iterations = 50;
  double keyframe_distance = 1.0;  // metres (sequence_poses): a scan this far from its keyframe becomes the next one
};

// The motion taking `moving`'s points into `fixed`'s frame, by point-to-point ICP from `guess` (for consecutive
// scans, the previous pair's motion: a car moves smoothly) on what stands above the ground: walls, poles, cars.
ScanRegistration register_scans(const PointCloud& fixed, const PointCloud& moving,
                                const Eigen::Isometry3d& guess = Eigen::Isometry3d::Identity(),
                                const RegistrationOptions& options = {});

// The pose of each scan of a sequence in the first scan's frame (a scan's frame -> the first's): each scan is
// registered against the latest keyframe (a scan keyframe_distance from the previous keyframe, or 10 scans on),
// starting from the motion of the step before. `progress` is called after each scan.
std::vector<Eigen::Isometry3d> sequence_poses(
    const std::vector<PointCloud>& scans, const RegistrationOptions& options = {},
    const std::function<void(size_t, const Eigen::Isometry3d&)>& progress = nullptr);

}  // namespace voxeld
