#include "geometry/box3d.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "common/error.h"

namespace voxeld {

void Box3D::validate() const {
  const std::array<double, 7> values = as_array();
  static const char* kNames[7] = {"x", "y", "z", "dx", "dy", "dz", "heading"};
  for (int i = 0; i < 7; ++i) {
    if (!std::isfinite(values[i])) throw invalid_input(std::string("box field ") + kNames[i] + " is not finite");
  }
  for (int i = 3; i < 6; ++i) {
    if (values[i] <= 0) {
      throw invalid_input(std::string("box field ") + kNames[i] + " must be positive, got " +
                          std::to_string(values[i]));
    }
  }
}

double wrap_angle(double radians) {
  double wrapped = std::fmod(radians + M_PI, 2.0 * M_PI);
  if (wrapped < 0) wrapped += 2.0 * M_PI;
  return wrapped - M_PI;
}

Corners3D box_corners(const Box3D& box) {
  // Unit template: x forward (+ front), y left, z up; bottom face first.
  static const double kTemplate[8][3] = {{1, 1, -1}, {1, -1, -1}, {-1, -1, -1}, {-1, 1, -1},
                                         {1, 1, 1},  {1, -1, 1},  {-1, -1, 1},  {-1, 1, 1}};
  const double c = std::cos(box.heading), s = std::sin(box.heading);
  Corners3D corners;
  for (int i = 0; i < 8; ++i) {
    const double lx = kTemplate[i][0] * box.dx / 2, ly = kTemplate[i][1] * box.dy / 2,
                 lz = kTemplate[i][2] * box.dz / 2;
    corners(i, 0) = box.x + c * lx - s * ly;
    corners(i, 1) = box.y + s * lx + c * ly;
    corners(i, 2) = box.z + lz;
  }
  return corners;
}

namespace {

// Precomputed per box so the inner loop over points does no trigonometry.
struct BoxTest {
  double x, y, z, half_dx, half_dy, half_dz, cos_h, sin_h, radius;

  explicit BoxTest(const Box3D& b)
      : x(b.x),
        y(b.y),
        z(b.z),
        half_dx(b.dx / 2),
        half_dy(b.dy / 2),
        half_dz(b.dz / 2),
        cos_h(std::cos(b.heading)),
        sin_h(std::sin(b.heading)),
        radius(std::hypot(b.dx / 2, b.dy / 2)) {}

  bool contains(double px, double py, double pz) const {
    if (std::abs(pz - z) > half_dz) return false;
    const double ox = px - x, oy = py - y;
    if (std::abs(ox) > radius || std::abs(oy) > radius) return false;
    // Rotate the offset by -heading into the box's own axes.
    const double lx = cos_h * ox + sin_h * oy;
    const double ly = -sin_h * ox + cos_h * oy;
    return std::abs(lx) <= half_dx && std::abs(ly) <= half_dy;
  }
};

}  // namespace

bool point_in_box(const Box3D& box, double px, double py, double pz) {
  return BoxTest(box).contains(px, py, pz);
}

int count_points_in_box(const Box3D& box, const PointCloud& cloud) {
  const BoxTest test(box);
  int count = 0;
  for (Eigen::Index i = 0; i < cloud.rows(); ++i) {
    count += test.contains(cloud(i, 0), cloud(i, 1), cloud(i, 2)) ? 1 : 0;
  }
  return count;
}

std::vector<bool> points_in_any_box(const std::vector<Box3D>& boxes, const PointCloud& cloud) {
  std::vector<BoxTest> tests;
  tests.reserve(boxes.size());
  for (const Box3D& b : boxes) tests.emplace_back(b);
  std::vector<bool> mask(static_cast<size_t>(cloud.rows()), false);
  for (Eigen::Index i = 0; i < cloud.rows(); ++i) {
    mask[static_cast<size_t>(i)] = std::any_of(tests.begin(), tests.end(), [&](const BoxTest& t) {
      return t.contains(cloud(i, 0), cloud(i, 1), cloud(i, 2));
    });
  }
  return mask;
}

}  // namespace voxeld
