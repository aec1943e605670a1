// KITTI object calibration files (training/calib/NNNNNN.txt) and the projections they define.
//   LiDAR -> rectified camera:  X_rect = R0_rect * Tr_velo_to_cam * [x y z 1]^T
//   rectified camera -> image:  [u v 1]^T ~ P2 * [X_rect 1]^T
#pragma once

#include <Eigen/Core>
#include <string>
#include <string_view>

namespace voxeld {

struct Calibration {
  Eigen::Matrix<double, 3, 4> P[4];  // P0..P3: projection of camera i (P2 = left colour)
  Eigen::Matrix3d R0_rect = Eigen::Matrix3d::Identity();
  Eigen::Matrix<double, 3, 4> Tr_velo_to_cam;  // LiDAR -> reference camera
  Eigen::Matrix<double, 3, 4> Tr_imu_to_velo;  // IMU -> LiDAR

  // 4 x 4 LiDAR -> rectified camera (R0_rect * Tr_velo_to_cam) and its inverse, derived once on load.
  Eigen::Matrix4d lidar_to_rect = Eigen::Matrix4d::Identity();
  Eigen::Matrix4d rect_to_lidar = Eigen::Matrix4d::Identity();

  Eigen::Vector3d lidar_to_camera(const Eigen::Vector3d& p) const;
  Eigen::Vector3d camera_to_lidar(const Eigen::Vector3d& p) const;
  // Rectified camera point -> pixel (u, v) through P2, and its depth (rectified z).
  Eigen::Vector2d camera_to_image(const Eigen::Vector3d& p) const;

  // Recomputes lidar_to_rect / rect_to_lidar after the matrices are set.
  void finalize();
};

// Throws naming the file, the line and the matrix: a missing matrix, a wrong value count, a non-numeric value.
Calibration read_calibration(const std::string& path);
Calibration parse_calibration(std::string_view content, const std::string& name);
std::string format_calibration(const Calibration& calib);

}  // namespace voxeld
