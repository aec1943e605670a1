#include "kitti/camera_geometry.h"

#include <algorithm>
#include <cmath>

namespace voxeld {

Box3D camera_to_lidar_box(const CameraBox& box, const Calibration& calib) {
  const Eigen::Vector3d centre_rect(box.x, box.y - box.h / 2.0, box.z);
  const Eigen::Vector3d centre = calib.camera_to_lidar(centre_rect);
  return Box3D{centre.x(), centre.y(), centre.z(), box.l, box.w, box.h, wrap_angle(-box.ry - M_PI / 2.0)};
}

CameraBox lidar_to_camera_box(const Box3D& box, const Calibration& calib) {
  const Eigen::Vector3d centre_rect = calib.lidar_to_camera(Eigen::Vector3d(box.x, box.y, box.z));
  CameraBox out;
  out.h = box.dz;
  out.w = box.dy;
  out.l = box.dx;
  out.x = centre_rect.x();
  out.y = centre_rect.y() + box.dz / 2.0;
  out.z = centre_rect.z();
  out.ry = wrap_angle(-box.heading - M_PI / 2.0);
  return out;
}

Corners3D camera_box_corners(const CameraBox& box) {
  const double xs[8] = {box.l / 2, box.l / 2, -box.l / 2, -box.l / 2, box.l / 2, box.l / 2, -box.l / 2, -box.l / 2};
  const double ys[8] = {0, 0, 0, 0, -box.h, -box.h, -box.h, -box.h};
  const double zs[8] = {box.w / 2, -box.w / 2, -box.w / 2, box.w / 2, box.w / 2, -box.w / 2, -box.w / 2, box.w / 2};
  const double c = std::cos(box.ry), s = std::sin(box.ry);
  Corners3D corners;
  for (int i = 0; i < 8; ++i) {
    corners(i, 0) = c * xs[i] + s * zs[i] + box.x;
    corners(i, 1) = ys[i] + box.y;
    corners(i, 2) = -s * xs[i] + c * zs[i] + box.z;
  }
  return corners;
}

std::vector<ClippedEdge> clip_edges_to_near_plane(const Corners3D& corners) {
  constexpr double kNearPlane = 0.1;  // metres; points closer than this project to infinity
  static const int kEdges[12][2] = {{0, 1}, {1, 2}, {2, 3}, {3, 0}, {4, 5}, {5, 6},
                                    {6, 7}, {7, 4}, {0, 4}, {1, 5}, {2, 6}, {3, 7}};
  std::vector<ClippedEdge> out;
  for (int e = 0; e < 12; ++e) {
    Eigen::Vector3d a = corners.row(kEdges[e][0]).transpose(), b = corners.row(kEdges[e][1]).transpose();
    if (a.z() < kNearPlane && b.z() < kNearPlane) continue;
    if (a.z() < kNearPlane) std::swap(a, b);
    if (b.z() < kNearPlane) b = a + (b - a) * ((a.z() - kNearPlane) / (a.z() - b.z()));
    out.push_back({a, b, e});
  }
  return out;
}

std::optional<Box2D> project_to_image_box(const Corners3D& corners, const Calibration& calib, ImageSize image) {
  double u_min = INFINITY, v_min = INFINITY, u_max = -INFINITY, v_max = -INFINITY;
  auto add = [&](const Eigen::Vector3d& p) {
    const Eigen::Vector2d uv = calib.camera_to_image(p);
    u_min = std::min(u_min, uv.x());
    u_max = std::max(u_max, uv.x());
    v_min = std::min(v_min, uv.y());
    v_max = std::max(v_max, uv.y());
  };
  for (const ClippedEdge& e : clip_edges_to_near_plane(corners)) {
    add(e.a);
    add(e.b);
  }
  if (!std::isfinite(u_min)) return std::nullopt;
  Box2D box{std::clamp(u_min, 0.0, image.width - 1.0), std::clamp(v_min, 0.0, image.height - 1.0),
            std::clamp(u_max, 0.0, image.width - 1.0), std::clamp(v_max, 0.0, image.height - 1.0)};
  if (box.x2 <= box.x1 || box.y2 <= box.y1) return std::nullopt;
  return box;
}

int count_points_in_camera_box(const CameraBox& box, const PointCloud& cloud, const Calibration& calib) {
  const Eigen::Matrix3d rotation = calib.lidar_to_rect.topLeftCorner<3, 3>();
  const Eigen::Vector3d translation = calib.lidar_to_rect.topRightCorner<3, 1>();
  const double c = std::cos(box.ry), s = std::sin(box.ry);
  int count = 0;
  for (Eigen::Index i = 0; i < cloud.rows(); ++i) {
    const Eigen::Vector3d p = rotation * Eigen::Vector3d(cloud(i, 0), cloud(i, 1), cloud(i, 2)) + translation -
                              Eigen::Vector3d(box.x, box.y, box.z);
    if (p.y() > 0 || p.y() < -box.h) continue;
    // Undo the label's rotation about camera y (the inverse of camera_box_corners' rotation).
    const double local_x = c * p.x() - s * p.z(), local_z = s * p.x() + c * p.z();
    count += (std::abs(local_x) <= box.l / 2 && std::abs(local_z) <= box.w / 2) ? 1 : 0;
  }
  return count;
}

double observation_alpha(const CameraBox& box) {
  return wrap_angle(box.ry - std::atan2(box.x, box.z));
}

std::vector<int> field_of_view_indices(const PointCloud& cloud, const Calibration& calib, ImageSize image) {
  // One 3 x 4 matrix LiDAR -> image and one row LiDAR -> rectified depth, as plain scalars so the loop is a few
  // multiply-adds a point. u in [0, W] is tested as 0 <= u*w <= W*w (w > 0 in front of the camera): no division.
  const Eigen::Matrix<double, 3, 4> m = calib.P[2] * calib.lidar_to_rect;
  const Eigen::RowVector4d d = calib.lidar_to_rect.row(2);
  const double width = image.width, height = image.height;
  const float* p = cloud.data();
  const Eigen::Index n = cloud.rows();
  std::vector<int> kept;
  kept.reserve(static_cast<size_t>(n / 4));
  for (Eigen::Index i = 0; i < n; ++i, p += 4) {
    const double x = p[0], y = p[1], z = p[2];
    const double depth = d(0) * x + d(1) * y + d(2) * z + d(3);
    if (!(depth > 0.001 && depth < 100.0)) continue;
    const double w = m(2, 0) * x + m(2, 1) * y + m(2, 2) * z + m(2, 3);
    if (!(w > 0)) continue;
    const double uw = m(0, 0) * x + m(0, 1) * y + m(0, 2) * z + m(0, 3);
    const double vw = m(1, 0) * x + m(1, 1) * y + m(1, 2) * z + m(1, 3);
    if (uw >= 0 && uw <= width * w && vw >= 0 && vw <= height * w) kept.push_back(static_cast<int>(i));
  }
  return kept;
}

PointCloud crop_to_field_of_view(const PointCloud& cloud, const Calibration& calib, ImageSize image) {
  const std::vector<int> kept = field_of_view_indices(cloud, calib, image);
  PointCloud out(static_cast<Eigen::Index>(kept.size()), 4);
  for (size_t k = 0; k < kept.size(); ++k) out.row(static_cast<Eigen::Index>(k)) = cloud.row(kept[k]);
  return out;
}

}  // namespace voxeld
