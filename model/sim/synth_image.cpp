// The camera image of a SynthKITTI scene: flat-shaded primitives over a ray-cast ground, so a synthetic frame can
// be looked at like a real one (and `voxeld render` projects boxes into it). OpenCV stays in this file.
#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "common/error.h"
#include "sim/synth_kitti.h"

namespace voxeld::sim {

namespace {

cv::Scalar shade(const Primitive& p, double light) {
  const double a = std::clamp(p.material.albedo, 0.0, 1.0);
  if (p.object >= 0) {
    // Objects in a colour of their own (hash of the index), darker for dark paints.
    const unsigned h = static_cast<unsigned>(p.object) * 2654435761u;
    const double base = 60 + 190 * a;
    return {base * (0.5 + 0.5 * ((h >> 8) & 255) / 255.0) * light,
            base * (0.5 + 0.5 * ((h >> 16) & 255) / 255.0) * light,
            base * (0.5 + 0.5 * ((h >> 24) & 255) / 255.0) * light};
  }
  if (p.material.pass_through > 0.2) return {40 * light, 110 * light, 60 * light};  // foliage
  const double g = (70 + 170 * a) * light;
  return {g * 0.95, g, g * 1.02};
}

}  // namespace

std::vector<unsigned char> render_scene_image(const Scene& scene, const Calibration& calib, ImageSize size) {
  cv::Mat image(size.height, size.width, CV_8UC3);
  // Camera centre and per-pixel rays in the LiDAR frame: invert P2's intrinsics, then rect -> LiDAR.
  const double fx = calib.P[2](0, 0), fy = calib.P[2](1, 1), cx = calib.P[2](0, 2), cy = calib.P[2](1, 2);
  const Eigen::Matrix3d rect_to_lidar = calib.rect_to_lidar.topLeftCorner<3, 3>();
  const Eigen::Vector3d centre = calib.camera_to_lidar(Eigen::Vector3d::Zero());
  const Eigen::Vector3d n(-scene.ground.slope_x, -scene.ground.slope_y, 1.0);
  for (int v = 0; v < size.height; ++v) {
    auto* row = image.ptr<cv::Vec3b>(v);
    for (int u = 0; u < size.width; ++u) {
      const Eigen::Vector3d dir = (rect_to_lidar * Eigen::Vector3d((u - cx) / fx, (v - cy) / fy, 1.0)).normalized();
      const double denom = n.dot(dir);
      const double t = denom < -1e-6 ? (scene.ground.z0 - n.dot(centre)) / denom : -1;
      if (t <= 0 || t > 200) {
        const double s = std::clamp(1.0 - v / (0.6 * size.height), 0.0, 1.0);
        row[u] = cv::Vec3b(static_cast<uchar>(235 - 30 * s), static_cast<uchar>(215 - 40 * s),
                           static_cast<uchar>(190 - 60 * s));
        continue;
      }
      const Eigen::Vector3d p = centre + t * dir;
      const double lateral = std::abs(scene.road.lateral(p.x(), p.y()));
      const double fog = std::clamp(t / 150.0, 0.0, 0.7);
      double g =
          lateral < scene.road.half_width ? 95 : (lateral < scene.road.half_width + scene.road.sidewalk ? 150 : 110);
      cv::Vec3d colour =
          lateral > scene.road.half_width + scene.road.sidewalk ? cv::Vec3d(70, 120, 100) : cv::Vec3d(g, g, g);
      if (lateral < 0.08 && std::fmod(std::abs(scene.road.along(p.x(), p.y())), 6.0) < 3.0) colour = {230, 230, 230};
      colour = colour * (1 - fog) + cv::Vec3d(220, 210, 200) * fog;
      row[u] = cv::Vec3b(static_cast<uchar>(colour[0]), static_cast<uchar>(colour[1]), static_cast<uchar>(colour[2]));
    }
  }

  // Primitives far to near.
  std::vector<const Primitive*> order;
  for (const Primitive& p : scene.primitives) order.push_back(&p);
  std::sort(order.begin(), order.end(), [&](const Primitive* a, const Primitive* b) {
    return (a->centre - centre).squaredNorm() > (b->centre - centre).squaredNorm();
  });
  const Eigen::Vector3d light_dir = Eigen::Vector3d(0.3, 0.5, 0.8).normalized();
  static const int kFaces[6][4] = {{0, 1, 2, 3}, {4, 5, 6, 7}, {0, 1, 5, 4}, {2, 3, 7, 6}, {1, 2, 6, 5}, {0, 3, 7, 4}};
  for (const Primitive* p : order) {
    const Box3D box{p->centre.x(),   p->centre.y(),   p->centre.z(), 2 * p->half.x(),
                    2 * p->half.y(), 2 * p->half.z(), p->yaw};
    const Corners3D corners = box_corners(box);
    std::array<cv::Point, 8> px;
    bool in_front = true;
    for (int k = 0; k < 8; ++k) {
      const Eigen::Vector3d rect = calib.lidar_to_camera(corners.row(k).transpose());
      if (rect.z() < 0.3) in_front = false;
      const Eigen::Vector2d uv = calib.camera_to_image(rect);
      px[static_cast<size_t>(k)] =
          cv::Point(static_cast<int>(std::clamp(uv.x(), -1e4, 1e4)), static_cast<int>(std::clamp(uv.y(), -1e4, 1e4)));
    }
    if (!in_front) continue;
    if (p->shape != Shape::Box) {
      std::vector<cv::Point> hull;
      cv::convexHull(std::vector<cv::Point>(px.begin(), px.end()), hull);
      if (p->shape == Shape::Sphere) {
        const cv::RotatedRect fit = cv::minAreaRect(hull);
        cv::ellipse(image, fit, shade(*p, 0.9), -1, cv::LINE_AA);
      } else {
        cv::fillConvexPoly(image, hull, shade(*p, 0.85), cv::LINE_AA);
      }
      continue;
    }
    for (const auto& face : kFaces) {
      Eigen::Vector3d mid = Eigen::Vector3d::Zero();
      for (int k : face) mid += corners.row(k).transpose() / 4;
      const Eigen::Vector3d normal = (mid - p->centre).normalized();
      if (normal.dot(centre - mid) <= 0) continue;  // facing away
      const double light = 0.55 + 0.45 * std::max(0.0, normal.dot(light_dir));
      const cv::Point poly[4] = {px[static_cast<size_t>(face[0])], px[static_cast<size_t>(face[1])],
                                 px[static_cast<size_t>(face[2])], px[static_cast<size_t>(face[3])]};
      cv::fillConvexPoly(image, poly, 4, shade(*p, light), cv::LINE_AA);
    }
  }
  std::vector<unsigned char> png;
  if (!cv::imencode(".png", image, png, {cv::IMWRITE_PNG_COMPRESSION, 1})) {
    throw Error(Error::Kind::Internal, "PNG encoding failed");
  }
  return png;
}

}  // namespace voxeld::sim
