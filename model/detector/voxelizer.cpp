#include "detector/voxelizer.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "sim/rng.h"

namespace voxeld {

Voxelizer::Voxelizer(const DetectorConfig& c)
    : range_(c.point_range),
      size_(c.voxel_size),
      grid_(c.grid()),
      max_points_(c.max_points_per_voxel),
      max_voxels_train_(c.max_voxels_train),
      max_voxels_test_(c.max_voxels_test) {}

Voxels Voxelizer::voxelize(const PointCloud& cloud, bool training, uint64_t seed) const {
  const int max_voxels = training ? max_voxels_train_ : max_voxels_test_;
  const int n = static_cast<int>(cloud.rows());
  // Fisher-Yates over point indices: one pass, seeded.
  std::vector<int> order(static_cast<size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  sim::Rng rng(seed);
  for (int i = n - 1; i > 0; --i)
    std::swap(order[static_cast<size_t>(i)], order[static_cast<size_t>(rng.next() % static_cast<uint64_t>(i + 1))]);

  thread_local std::vector<int32_t> cell_to_voxel;  // -1 = empty; sized once per grid, reset where touched
  const size_t cells = static_cast<size_t>(grid_[0]) * grid_[1] * grid_[2];
  if (cell_to_voxel.size() != cells) cell_to_voxel.assign(cells, -1);

  Voxels v;
  v.max_points = max_points_;
  std::vector<size_t> touched;
  std::vector<int> members;  // (V, T) point indices
  for (int k = 0; k < n; ++k) {
    const int i = order[static_cast<size_t>(k)];
    const double x = cloud(i, 0), y = cloud(i, 1), z = cloud(i, 2);
    const int cx = static_cast<int>(std::floor((x - range_[0]) / size_[0]));
    const int cy = static_cast<int>(std::floor((y - range_[1]) / size_[1]));
    const int cz = static_cast<int>(std::floor((z - range_[2]) / size_[2]));
    if (cx < 0 || cy < 0 || cz < 0 || cx >= grid_[0] || cy >= grid_[1] || cz >= grid_[2]) continue;
    const size_t cell =
        (static_cast<size_t>(cz) * grid_[1] + static_cast<size_t>(cy)) * grid_[0] + static_cast<size_t>(cx);
    int32_t voxel = cell_to_voxel[cell];
    if (voxel < 0) {
      if (v.num_voxels >= max_voxels) continue;
      voxel = v.num_voxels++;
      cell_to_voxel[cell] = voxel;
      touched.push_back(cell);
      v.coords.insert(v.coords.end(), {cz, cy, cx});
      v.num_points.push_back(0);
      members.resize(members.size() + static_cast<size_t>(max_points_), -1);
    }
    int32_t& count = v.num_points[static_cast<size_t>(voxel)];
    if (count < max_points_) members[static_cast<size_t>(voxel) * max_points_ + static_cast<size_t>(count++)] = i;
  }
  for (size_t cell : touched) cell_to_voxel[cell] = -1;

  // Features: the point, then its offset from the mean of the voxel's kept points.
  v.features.assign(static_cast<size_t>(v.num_voxels) * max_points_ * 7, 0.0f);
  for (int voxel = 0; voxel < v.num_voxels; ++voxel) {
    const int count = v.num_points[static_cast<size_t>(voxel)];
    double mean[3] = {0, 0, 0};
    for (int p = 0; p < count; ++p) {
      const int i = members[static_cast<size_t>(voxel) * max_points_ + static_cast<size_t>(p)];
      for (int a = 0; a < 3; ++a) mean[a] += cloud(i, a);
    }
    for (double& m : mean) m /= count;
    for (int p = 0; p < count; ++p) {
      const int i = members[static_cast<size_t>(voxel) * max_points_ + static_cast<size_t>(p)];
      float* f = &v.features[(static_cast<size_t>(voxel) * max_points_ + static_cast<size_t>(p)) * 7];
      f[0] = cloud(i, 0), f[1] = cloud(i, 1), f[2] = cloud(i, 2), f[3] = cloud(i, 3);
      f[4] = static_cast<float>(cloud(i, 0) - mean[0]);
      f[5] = static_cast<float>(cloud(i, 1) - mean[1]);
      f[6] = static_cast<float>(cloud(i, 2) - mean[2]);
    }
  }
  return v;
}

}  // namespace voxeld
