// The ground of a real scan, estimated from its points: a RANSAC plane (PCL's sample consensus) through the low
// points, refined on a 2 m grid by the mean height of the plane's inliers in each cell, so a gentle slope or a
// crowned road is followed. Used to stand inserted and pasted objects on the real ground.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "io/point_cloud.h"

namespace voxeld::sim {

class GroundEstimate {
 public:
  // Throws InvalidInput when the scan holds too few low points for a plane (not a road scene).
  static GroundEstimate fit(const PointCloud& points);
  // Ground height at (x, y): the cell's inlier mean where the cell saw ground, else the plane.
  double height(double x, double y) const;
  // Whether the scan saw ground near (x, y): the cell holds at least a few inliers.
  bool observed(double x, double y) const;
  // z = a x + b y + c
  const Eigen::Vector3d& plane() const { return plane_; }

 private:
  static constexpr double kCell = 2.0, kHalfExtent = 80.0;
  static constexpr int kCells = static_cast<int>(2 * kHalfExtent / kCell);
  int cell(double x, double y) const;
  Eigen::Vector3d plane_ = Eigen::Vector3d(0, 0, -1.73);
  std::vector<float> cell_height_;  // (kCells * kCells,), NaN where unobserved
};

}  // namespace voxeld::sim
