// Ray casting against a Scene from the sensor: an azimuth index over the primitives (most rays test a handful),
// exact ray-box, ray-cylinder, ray-sphere and ray-plane intersections, all hits along a ray in order.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "sim/scene.h"

namespace voxeld::sim {

struct Hit {
  double t = 0;                                       // distance along the (unit) ray
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // unit surface normal
  const Primitive* primitive = nullptr;               // nullptr: the ground
};

// Distance t > 0 to the primitive's surface along the unit ray, and the normal there; false when missed.
bool intersect(const Primitive& p, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, Hit& hit);
bool intersect_ground(const Ground& g, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, Hit& hit);

class SceneIndex {
 public:
  // Index for rays from `origin`; extra primitives (the sensor's own car) are indexed too.
  SceneIndex(const Scene& scene, const Eigen::Vector3d& origin, const std::vector<Primitive>* extra = nullptr);

  // Every hit along the unit ray from the index's origin up to max_t, nearest first (ground included).
  void cast_all(const Eigen::Vector3d& dir, double max_t, std::vector<Hit>& hits) const;

 private:
  static constexpr int kBins = 1440;  // 0.25 degrees of azimuth each
  const Scene& scene_;
  Eigen::Vector3d origin_;
  std::vector<std::vector<const Primitive*>> bins_;
  std::vector<const Primitive*> everywhere_;  // primitives around the origin: in every bin
};

}  // namespace voxeld::sim
