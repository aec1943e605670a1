#include "sim/lidar.h"

#include <algorithm>
#include <cmath>

#include "sim/raycast.h"

namespace voxeld::sim {

double LidarModel::elevation_deg(int laser) const {
  // Upper block: lasers 0..31, lower block 32..63 (the real frames' ring order, top first).
  return laser < 32 ? 2.4 - laser * (10.2 / 31.0) : -8.2 - (laser - 32) * (15.5 / 31.0);
}

std::vector<Primitive> ego_vehicle(const Ground& ground) {
  // Roof 0.6 m under the sensor, which sits 1.2 m behind the front of a 4.2 m car.
  Primitive car;
  car.shape = Shape::Box;
  const double bottom = ground.z0 + 0.25, top = -0.6;
  car.centre = Eigen::Vector3d(-0.9, 0.0, (bottom + top) / 2);
  car.half = Eigen::Vector3d(2.4, 0.85, (top - bottom) / 2);
  car.object = -2;
  return {car};
}

Scan scan_scene(const Scene& scene, const LidarModel& model, Rng& rng) {
  const std::vector<Primitive> ego = ego_vehicle(scene.ground);
  const Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  const SceneIndex index(scene, origin, &ego);
  Scan scan;
  std::vector<float> values;
  values.reserve(static_cast<size_t>(model.lasers * model.azimuth_steps) * 4 / 2);
  std::vector<Hit> hits;
  const double step = 2 * M_PI / model.azimuth_steps;
  for (int laser = 0; laser < model.lasers; ++laser) {
    const double elevation = (model.elevation_deg(laser) + rng.normal(0, 0.03)) * M_PI / 180.0;
    const double azimuth0 = rng.uniform(0, step);  // each laser fires at its own azimuth offset
    // Per-laser intensity calibration: the real frames hold ~15% of returns near zero reflectance on every kind
    // of surface, which a few weak-gain lasers explain.
    const double gain = rng.chance(0.15) ? rng.uniform(0.0, 0.25) : rng.uniform(0.85, 1.15);
    const double ce = std::cos(elevation), se = std::sin(elevation);
    for (int k = 0; k < model.azimuth_steps; ++k) {
      const double az = azimuth0 + k * step;
      const Eigen::Vector3d dir(ce * std::cos(az), ce * std::sin(az), se);
      index.cast_all(dir, model.max_range, hits);
      const Hit* accepted = nullptr;
      for (const Hit& h : hits) {
        if (h.primitive != nullptr && h.primitive->material.pass_through > 0 &&
            rng.chance(h.primitive->material.pass_through)) {
          continue;  // through glass or foliage to what lies behind
        }
        accepted = &h;
        break;
      }
      if (accepted == nullptr) continue;                                                  // sky
      if (accepted->primitive != nullptr && accepted->primitive->object == -2) continue;  // own car
      if (rng.chance(model.random_dropout)) continue;

      const double range = accepted->t + rng.normal(0, model.range_noise);
      const double cos_incidence = std::clamp(-accepted->normal.dot(dir), 0.0, 1.0);
      double albedo, glossiness = 1.0;
      if (accepted->primitive == nullptr) {
        // Ground: asphalt on the road with a dashed centre line, earth and grass beyond the sidewalks.
        const Eigen::Vector3d p = origin + accepted->t * dir;
        const double v = scene.road.lateral(p.x(), p.y()), u = scene.road.along(p.x(), p.y());
        const bool marking = std::abs(v) < 0.08 && std::fmod(std::abs(u), 6.0) < 3.0;
        albedo = marking ? 0.75 : (std::abs(v) < scene.road.half_width ? scene.road.asphalt : 0.4);
      } else {
        albedo = accepted->primitive->material.albedo;
        glossiness = accepted->primitive->material.glossiness;
      }
      // Photon-counting detection: a return is seen with probability 1 - exp(-signal / weak_signal).
      const double signal =
          albedo * std::pow(std::max(cos_incidence, 0.02), glossiness) * (30.0 / range) * (30.0 / range);
      if (!rng.chance(1.0 - std::exp(-signal / model.weak_signal))) continue;

      const Eigen::Vector3d p = origin + range * dir;
      // KITTI's reflectance depends little on incidence and falls off with range.
      const double reflectance =
          std::clamp(gain * albedo * (0.75 + 0.25 * cos_incidence) * (1.0 - 0.2 * std::min(1.0, range / 50.0)) +
                         rng.normal(0, model.reflectance_noise),
                     0.0, 0.99);
      values.insert(values.end(), {static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z()),
                                   static_cast<float>(std::round(reflectance * 100.0) / 100.0)});
      scan.object.push_back(accepted->primitive != nullptr ? accepted->primitive->object : -1);
      scan.laser.push_back(laser);
    }
  }
  scan.points = Eigen::Map<const PointCloud>(values.data(), static_cast<Eigen::Index>(values.size() / 4), 4);
  return scan;
}

}  // namespace voxeld::sim
