// Random sparse volumes for the sparse convolution and RoI pooling tests (LibTorch; the net tests only).
#pragma once

#include <torch/torch.h>

#include <random>
#include <vector>

#include "net/sparse_ops.h"

namespace voxeld::net {

// A random sparse volume: each site of the grid active with probability `fill`.
inline SparseVolume random_volume(const Int3& shape, int64_t batch, int64_t channels, double fill, uint64_t seed,
                                  torch::Dtype dtype = torch::kFloat32) {
  std::mt19937_64 rng(seed);
  std::bernoulli_distribution active(fill);
  std::vector<int64_t> sites;
  for (int64_t b = 0; b < batch; ++b)
    for (int64_t z = 0; z < shape[0]; ++z)
      for (int64_t y = 0; y < shape[1]; ++y)
        for (int64_t x = 0; x < shape[2]; ++x)
          if (active(rng)) sites.insert(sites.end(), {b, z, y, x});
  SparseVolume v;
  const int64_t n = static_cast<int64_t>(sites.size() / 4);
  v.indices = torch::from_blob(sites.data(), {n, 4}, torch::kInt64).clone();
  torch::manual_seed(seed);
  v.features = torch::randn({n, channels}, torch::TensorOptions().dtype(dtype));
  v.shape = shape;
  v.batch_size = batch;
  return v;
}

}  // namespace voxeld::net
