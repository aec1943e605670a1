// A Velodyne HDL-64E as KITTI mounted it: 1.73 m above the road on the roof of the recording car, 64 lasers in
// two blocks (+2.4 to -7.8 degrees at 1/3 degree, -8.2 to -23.7 at 1/2 degree; measured from the real frames),
// 2144 azimuth steps a revolution (0.168 degrees: the real frames hold at most 2144 returns a ring), range
// noise, weak returns dropped by an incidence and range model, reflectance from the material's albedo.
#pragma once

#include <array>
#include <vector>

#include "io/point_cloud.h"
#include "sim/rng.h"
#include "sim/scene.h"

namespace voxeld::sim {

struct LidarModel {
  int lasers = 64;
  int azimuth_steps = 2144;
  double max_range = 120.0;
  double range_noise = 0.02;  // metres, one sigma
  double reflectance_noise = 0.05;
  double random_dropout = 0.02;  // returns lost whatever the surface
  // A return is kept with probability 1 - exp(-signal / weak_signal), signal =
  // albedo * cos(incidence)^glossiness * (30 m / range)^2.
  double weak_signal = 0.015;
  double elevation_deg(int laser) const;
};

struct Scan {
  PointCloud points;        // (N, 4) in scan order: laser by laser, azimuth increasing from 0
  std::vector<int> object;  // (N,) index into Scene::objects, -1 for background
  std::vector<int> laser;   // (N,) ring of each point
};

Scan scan_scene(const Scene& scene, const LidarModel& model, Rng& rng);

// The recording car under the sensor: rays that hit it give no return.
std::vector<Primitive> ego_vehicle(const Ground& ground);

}  // namespace voxeld::sim
