// Voxelization in one O(n) pass, as VoxelNet does it: points are shuffled with a seeded generator (so that keeping
// the first T points of a voxel, and the first max_voxels voxels, is random sampling), binned through a dense
// cell -> voxel table that is reset only where it was touched, and given VoxelNet's 7 point features.
#pragma once

#include <cstdint>
#include <vector>

#include "detector/config.h"
#include "io/point_cloud.h"

namespace voxeld {

struct Voxels {
  int num_voxels = 0;
  int max_points = 0;               // T
  std::vector<float> features;      // (V, T, 7) [x, y, z, r, x - cx, y - cy, z - cz], zero padding
  std::vector<int32_t> num_points;  // (V,) points kept in each voxel, 1..T
  std::vector<int32_t> coords;      // (V, 3) [z, y, x] voxel indices
};

class Voxelizer {
 public:
  explicit Voxelizer(const DetectorConfig& config);
  // `seed` drives the sampling; training passes a fresh one a step, inference a fixed one.
  Voxels voxelize(const PointCloud& cloud, bool training, uint64_t seed) const;

 private:
  std::array<double, 6> range_;
  std::array<double, 3> size_;
  std::array<int, 3> grid_;
  int max_points_, max_voxels_train_, max_voxels_test_;
};

}  // namespace voxeld
