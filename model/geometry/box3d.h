// The one box convention of voxeld, used everywhere inside the library (OpenPCDet's):
//   Box3D = [x, y, z, dx, dy, dz, heading] in the LiDAR frame (x forward, y left, z up, metres).
//   (x, y, z) is the box's geometric centre, (dx, dy, dz) its length, width and height along its own axes,
//   heading the yaw about +z from the LiDAR x axis, counter-clockwise, wrapped to [-pi, pi).
// KITTI's camera-frame labels (bottom centre, h w l, ry) are converted at the edge (kitti/camera_geometry.h).
#pragma once

#include <Eigen/Core>
#include <array>
#include <vector>

#include "io/point_cloud.h"

namespace voxeld {

struct Box3D {
  double x = 0, y = 0, z = 0;     // centre, LiDAR frame
  double dx = 0, dy = 0, dz = 0;  // length (along heading), width, height
  double heading = 0;             // yaw about +z, radians

  std::array<double, 7> as_array() const { return {x, y, z, dx, dy, dz, heading}; }
  static Box3D from_array(const std::array<double, 7>& a) { return {a[0], a[1], a[2], a[3], a[4], a[5], a[6]}; }

  // Throws InvalidInput when a value is NaN/Inf or a size is not positive.
  void validate() const;
};

using Corners3D = Eigen::Matrix<double, 8, 3>;  // (8, 3): rows 0-3 the bottom face, 4-7 the top, same order

// Wraps an angle to [-pi, pi).
double wrap_angle(double radians);

// (8, 3) corners in the box's frame of reference (LiDAR for a Box3D).
Corners3D box_corners(const Box3D& box);

// Whether a point lies inside (or on the surface of) the box.
bool point_in_box(const Box3D& box, double px, double py, double pz);

// Number of points of the cloud inside the box; an axis-aligned pre-check keeps it O(N) with a small constant.
int count_points_in_box(const Box3D& box, const PointCloud& cloud);

// Mask (N,) of the points inside any of the boxes.
std::vector<bool> points_in_any_box(const std::vector<Box3D>& boxes, const PointCloud& cloud);

}  // namespace voxeld
