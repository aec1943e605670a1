#include "sim/raycast.h"

#include <algorithm>
#include <cmath>

namespace voxeld::sim {

namespace {

constexpr double kEpsilon = 1e-6;

bool ray_box(const Primitive& p, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, Hit& hit) {
  // Into the box's frame: rotate by -yaw about z.
  const double c = std::cos(p.yaw), s = std::sin(p.yaw);
  const Eigen::Vector3d o = origin - p.centre;
  const Eigen::Vector3d lo(c * o.x() + s * o.y(), -s * o.x() + c * o.y(), o.z());
  const Eigen::Vector3d ld(c * dir.x() + s * dir.y(), -s * dir.x() + c * dir.y(), dir.z());
  double t_near = -INFINITY, t_far = INFINITY;
  int axis = -1;
  double sign = 0;
  for (int k = 0; k < 3; ++k) {
    if (std::abs(ld[k]) < 1e-12) {
      if (std::abs(lo[k]) > p.half[k]) return false;
      continue;
    }
    double t0 = (-p.half[k] - lo[k]) / ld[k], t1 = (p.half[k] - lo[k]) / ld[k];
    double face = -1;
    if (t0 > t1) std::swap(t0, t1), face = 1;
    if (t0 > t_near) t_near = t0, axis = k, sign = face;
    t_far = std::min(t_far, t1);
    if (t_near > t_far) return false;
  }
  if (t_near <= kEpsilon || axis < 0) return false;  // behind, or the origin is inside
  Eigen::Vector3d local_normal = Eigen::Vector3d::Zero();
  local_normal[axis] = sign;
  hit.t = t_near;
  hit.normal = Eigen::Vector3d(c * local_normal.x() - s * local_normal.y(), s * local_normal.x() + c * local_normal.y(),
                               local_normal.z());
  hit.primitive = &p;
  return true;
}

bool ray_cylinder(const Primitive& p, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, Hit& hit) {
  const double r = p.half.x(), zlo = p.centre.z() - p.half.z(), zhi = p.centre.z() + p.half.z();
  const double ox = origin.x() - p.centre.x(), oy = origin.y() - p.centre.y();
  double best = INFINITY;
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  const double a = dir.x() * dir.x() + dir.y() * dir.y();
  if (a > 1e-12) {
    const double b = 2 * (ox * dir.x() + oy * dir.y()), cc = ox * ox + oy * oy - r * r;
    const double disc = b * b - 4 * a * cc;
    if (disc >= 0) {
      const double t = (-b - std::sqrt(disc)) / (2 * a);
      const double z = origin.z() + t * dir.z();
      if (t > kEpsilon && z >= zlo && z <= zhi) {
        best = t;
        normal = Eigen::Vector3d(ox + t * dir.x(), oy + t * dir.y(), 0).normalized();
      }
    }
  }
  // Caps, for rays from above or below.
  if (std::abs(dir.z()) > 1e-12) {
    for (double zc : {zhi, zlo}) {
      const double t = (zc - origin.z()) / dir.z();
      if (t > kEpsilon && t < best) {
        const double x = ox + t * dir.x(), y = oy + t * dir.y();
        if (x * x + y * y <= r * r) best = t, normal = Eigen::Vector3d(0, 0, zc == zhi ? 1 : -1);
      }
    }
  }
  if (!std::isfinite(best)) return false;
  hit.t = best;
  hit.normal = normal;
  hit.primitive = &p;
  return true;
}

bool ray_sphere(const Primitive& p, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, Hit& hit) {
  const Eigen::Vector3d o = origin - p.centre;
  const double b = o.dot(dir), cc = o.squaredNorm() - p.half.x() * p.half.x();
  const double disc = b * b - cc;
  if (disc < 0) return false;
  const double t = -b - std::sqrt(disc);
  if (t <= kEpsilon) return false;
  hit.t = t;
  hit.normal = (o + t * dir).normalized();
  hit.primitive = &p;
  return true;
}

}  // namespace

bool intersect(const Primitive& p, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, Hit& hit) {
  switch (p.shape) {
    case Shape::Box: return ray_box(p, origin, dir, hit);
    case Shape::Cylinder: return ray_cylinder(p, origin, dir, hit);
    case Shape::Sphere: return ray_sphere(p, origin, dir, hit);
  }
  return false;
}

bool intersect_ground(const Ground& g, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, Hit& hit) {
  // z = z0 + sx x + sy y  <=>  n . p = z0 with n = (-sx, -sy, 1).
  const Eigen::Vector3d n(-g.slope_x, -g.slope_y, 1.0);
  const double denom = n.dot(dir);
  if (denom >= -1e-9) return false;  // parallel or going up
  const double t = (g.z0 - n.dot(origin)) / denom;
  if (t <= kEpsilon) return false;
  hit.t = t;
  hit.normal = n.normalized();
  hit.primitive = nullptr;
  return true;
}

SceneIndex::SceneIndex(const Scene& scene, const Eigen::Vector3d& origin, const std::vector<Primitive>* extra)
    : scene_(scene), origin_(origin), bins_(kBins) {
  auto index = [&](const Primitive& p) {
    const double dx = p.centre.x() - origin.x(), dy = p.centre.y() - origin.y();
    const double d = std::hypot(dx, dy), r = p.bounding_radius() + 0.05;
    if (d <= r) {
      everywhere_.push_back(&p);
      return;
    }
    const double az = std::atan2(dy, dx), half = std::asin(std::min(1.0, r / d));
    const int first = static_cast<int>(std::floor((az - half + M_PI) / (2 * M_PI) * kBins));
    const int last = static_cast<int>(std::floor((az + half + M_PI) / (2 * M_PI) * kBins));
    for (int b = first; b <= last; ++b) bins_[static_cast<size_t>(((b % kBins) + kBins) % kBins)].push_back(&p);
  };
  for (const Primitive& p : scene.primitives) index(p);
  if (extra != nullptr)
    for (const Primitive& p : *extra) index(p);
}

void SceneIndex::cast_all(const Eigen::Vector3d& dir, double max_t, std::vector<Hit>& hits) const {
  hits.clear();
  Hit hit;
  if (scene_.has_ground && intersect_ground(scene_.ground, origin_, dir, hit) && hit.t <= max_t) hits.push_back(hit);
  const double az = std::atan2(dir.y(), dir.x());
  const int bin = std::clamp(static_cast<int>((az + M_PI) / (2 * M_PI) * kBins), 0, kBins - 1);
  for (const auto* list : {&bins_[static_cast<size_t>(bin)], &everywhere_}) {
    for (const Primitive* p : *list) {
      if (intersect(*p, origin_, dir, hit) && hit.t <= max_t) hits.push_back(hit);
    }
  }
  std::sort(hits.begin(), hits.end(), [](const Hit& a, const Hit& b) { return a.t < b.t; });
}

}  // namespace voxeld::sim
