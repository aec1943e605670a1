// backbone_3d: the middle layers, dense (Conv3D) or sparse, and the levels the RoI head pools from.
#include <cmath>

#include "net/stages.h"
#include "net/train_kernels.h"

namespace voxeld {

namespace net {

FoldedConv3dImpl::FoldedConv3dImpl(int in, int out, int stride, int pad) : stride_z(stride), pad_z(pad) {
  weight = register_parameter("weight", torch::empty({out, in, 3, 3, 3}));
  torch::nn::init::kaiming_uniform_(weight, std::sqrt(5.0));  // torch::nn::Conv3d's default initialisation
}

torch::Tensor FoldedConv3dImpl::forward(const torch::Tensor& x) {
  const int64_t b = x.size(0), c = x.size(1), h = x.size(3), w = x.size(4);
  const auto padded = pad_z > 0 ? torch::constant_pad_nd(x, {0, 0, 0, 0, pad_z, pad_z}) : x;  // (B, C, D + 2p, H, W)
  const int64_t depth_out = (padded.size(2) - 3) / stride_z + 1;
  std::vector<torch::Tensor> windows;
  for (int64_t z = 0; z < depth_out; ++z)
    windows.push_back(padded.narrow(2, z * stride_z, 3).reshape({b, c * 3, h, w}));
  const auto folded = torch::stack(windows, 1).reshape({b * depth_out, c * 3, h, w});  // channel = cin * 3 + kz
  const auto kernel = weight.reshape({weight.size(0), c * 3, 3, 3});
  const auto y = torch::conv2d(folded, kernel, {}, 1, 1);  // (B * D', Cout, H, W)
  return y.reshape({b, depth_out, weight.size(0), h, w}).permute({0, 2, 1, 3, 4});
}

MiddleConv3dImpl::MiddleConv3dImpl(const DetectorConfig& c, int in) : grid(c.grid()), in_channels(in) {
  if (c.middle == MiddleKind::None) {
    out_channels = in;
    out_depth = grid[2];
    return;
  }
  const auto& m = c.middle_channels;
  auto block = [&](int cin, int cout, std::array<int64_t, 3> stride, std::array<int64_t, 3> pad) {
    convs->push_back(FoldedConv3d(cin, cout, static_cast<int>(stride[0]), static_cast<int>(pad[0])));
    convs->push_back(
        torch::nn::BatchNorm3d(torch::nn::BatchNorm3dOptions(cout).eps(1e-3).momentum(kBatchNormMomentum)));
    convs->push_back(torch::nn::ReLU());
  };
  block(in, m[0], {2, 1, 1}, {1, 1, 1});
  block(m[0], m[1], {1, 1, 1}, {0, 1, 1});
  block(m[1], m[2], {2, 1, 1}, {1, 1, 1});
  register_module("convs", convs);
  out_channels = m[2];
  const int d1 = (grid[2] + 2 - 3) / 2 + 1, d2 = d1 - 2;
  out_depth = (d2 + 2 - 3) / 2 + 1;
  keep_levels = c.roi_head;
}

namespace {

// Each site's z mapped to the output of a 3-wide kernel with this stride and padding whose centre lies nearest
// (centre of output o: input o * stride - pad + 1), each site once.
torch::Tensor map_sites_z(const torch::Tensor& sites, int stride, int pad, int64_t depth_out) {
  auto out = sites.clone();
  auto z = out.select(1, 1);
  z.copy_((z + (pad - 1 + stride / 2)).div(stride, "floor").clamp(0, depth_out - 1));
  return std::get<0>(torch::unique_dim(out, 0));
}

// A dense volume's features at the given sites: (B, C, D, H, W), (N, 4) [b, z, y, x] -> (N, C).
torch::Tensor features_at(const torch::Tensor& volume, const torch::Tensor& sites) {
  const auto s = sites.to(volume.device());
  return volume.permute({0, 2, 3, 4, 1}).index({s.select(1, 0), s.select(1, 1), s.select(1, 2), s.select(1, 3)});
}

}  // namespace

Backbone3dOutput MiddleConv3dImpl::forward(const VfeOutput& vfe, const VoxelBatch& batch) {
  // Scatter (V, C) into the dense (B, C, nz, ny, nx) volume.
  const int64_t nz = grid[2], ny = grid[1], nx = grid[0];
  auto dense = torch::zeros({batch.batch_size, nz * ny * nx, in_channels}, vfe.voxel_features.options());
  const auto& co = batch.coords;
  auto flat = (co.select(1, 1) * ny + co.select(1, 2)) * nx + co.select(1, 3);
  dense.index_put_({co.select(1, 0), flat}, vfe.voxel_features);
  auto volume = dense.permute({0, 2, 1}).reshape({batch.batch_size, in_channels, nz, ny, nx});
  if (convs->size() == 0) return {volume, {}};
  if (!keep_levels) return {convs->forward(volume), {}};
  Backbone3dOutput out;
  torch::Tensor sites = co.to(torch::kCPU, torch::kInt64);
  const int strides[3] = {2, 1, 2}, pads[3] = {1, 0, 1};
  for (size_t k = 0; k < 3; ++k) {
    volume = convs[3 * k]->as<FoldedConv3d>()->forward(volume);
    volume = torch::relu(convs[3 * k + 1]->as<torch::nn::BatchNorm3d>()->forward(volume));
    sites = map_sites_z(sites, strides[k], pads[k], volume.size(2));
    out.levels.push_back({features_at(volume, sites), sites, {volume.size(2), ny, nx}, batch.batch_size});
  }
  out.volume = volume;
  return out;
}

SparseConvBlockImpl::SparseConvBlockImpl(int in, int out, int kernel_volume) {
  weight = register_parameter("weight", torch::empty({kernel_volume, in, out}));
  // As Conv3d's default (kaiming uniform, a = sqrt 5) over the fan-in of K * in.
  const double bound = 1.0 / std::sqrt(static_cast<double>(kernel_volume) * in);
  torch::nn::init::uniform_(weight, -bound, bound);
  norm = register_module(
      "norm", torch::nn::BatchNorm1d(torch::nn::BatchNorm1dOptions(out).eps(1e-3).momentum(kBatchNormMomentum)));
}

torch::Tensor SparseConvBlockImpl::forward(const torch::Tensor& features, const Rulebook& rulebook) {
  const bool fused = fused_training && torch::GradMode::is_enabled();
  return torch::relu(
      norm(fused ? sparse_conv_train(features, weight, rulebook) : sparse_conv(features, weight, rulebook)));
}

MiddleSparseImpl::MiddleSparseImpl(const DetectorConfig& c, int in) : strides(c.middle_strides), grid(c.grid()) {
  const auto& m = c.middle_channels;
  int depth = grid[2];
  for (size_t k = 0; k < m.size(); ++k) {
    torch::nn::ModuleList level;
    // Level 1 starts with the submanifold conv_input; later levels with their strided conv.
    level->push_back(SparseConvBlock(k == 0 ? in : m[k - 1], m[k]));
    for (int j = k == 0 ? 1 : 0; j < c.middle_subm; ++j) level->push_back(SparseConvBlock(m[k], m[k]));
    levels.push_back(register_module("conv" + std::to_string(k + 1), level));
    if (k > 0) depth = (depth - 1) / 2 + 1;
  }
  out_channels = m.back();
  if (c.middle_out > 0) {
    conv_out = register_module("conv_out", SparseConvBlock(m.back(), c.middle_out, 3));
    out_channels = c.middle_out;
    depth = (depth - 3) / 2 + 1;
  }
  out_depth = depth;
}

Backbone3dOutput MiddleSparseImpl::forward(const VfeOutput& vfe, const VoxelBatch& batch) {
  return forward_with(vfe, batch, [&](size_t level, size_t index, const torch::Tensor& f, const Rulebook& rulebook) {
    SparseConvBlockImpl* block = level < levels.size() ? levels[level][index]->as<SparseConvBlock>() : conv_out.get();
    return block->forward(f, rulebook);
  });
}

Backbone3dOutput MiddleSparseImpl::forward_with(const VfeOutput& vfe, const VoxelBatch& batch,
                                                const BlockFn& run_block) {
  const Int3 k3{3, 3, 3};
  Backbone3dOutput out;
  torch::Tensor sites = batch.coords.to(torch::kCPU, torch::kInt64);  // (V, 4) [b, z, y, x]
  Int3 shape{grid[2], grid[1], grid[0]};                              // (nz, ny, nx)
  torch::Tensor f = vfe.voxel_features;                               // (V, C)
  for (size_t k = 0; k < levels.size(); ++k) {
    size_t first_subm = 0;
    if (k > 0) {
      const int64_t s = strides[k];
      const Rulebook down = strided_rulebook(sites, shape, k3, {2, s, s}, {1, 1, 1});
      f = run_block(k, 0, f, down);  // (V_k, m_k)
      sites = down.out_indices, shape = down.out_shape;
      first_subm = 1;
    }
    if (first_subm < levels[k]->size()) {
      const Rulebook subm = submanifold_rulebook(sites, shape, k3);
      for (size_t j = first_subm; j < levels[k]->size(); ++j) f = run_block(k, j, f, subm);
    }
    out.levels.push_back({f, sites, shape, batch.batch_size});
  }
  if (conv_out) {
    const Rulebook r = strided_rulebook(sites, shape, {3, 1, 1}, {2, 1, 1}, {0, 0, 0});
    out.volume = to_dense({run_block(levels.size(), 0, f, r), r.out_indices, r.out_shape, batch.batch_size});
  } else {
    out.volume = to_dense(out.levels.back());  // (B, m_last, D', ny / s, nx / s)
  }
  return out;
}

std::vector<RoiLevel> roi_levels_of(const DetectorConfig& c) {
  // Every level's voxel size and grid origin: a 3-wide kernel with stride s and padding p centres output o on
  // input o * s - p + 1, so the output grid's origin moves by (1.5 - p - s / 2) input voxels.
  std::vector<RoiLevel> all;
  std::array<double, 3> size = c.voxel_size, origin = {c.point_range[0], c.point_range[1], c.point_range[2]};
  auto through = [&](int axis, int stride, int pad) {
    origin[static_cast<size_t>(axis)] += (1.5 - pad - 0.5 * stride) * size[static_cast<size_t>(axis)];
    size[static_cast<size_t>(axis)] *= stride;
  };
  if (c.middle == MiddleKind::Sparse) {
    for (size_t k = 0; k < c.middle_channels.size(); ++k) {
      if (k > 0) through(0, c.middle_strides[k], 1), through(1, c.middle_strides[k], 1), through(2, 2, 1);
      all.push_back({c.middle_channels[k], size, 0, origin});
    }
  } else {
    const int strides[3] = {2, 1, 2}, pads[3] = {1, 0, 1};
    for (size_t k = 0; k < 3; ++k) {
      through(2, strides[k], pads[k]);
      all.push_back({c.middle_channels[k], size, 0, origin});
    }
  }
  std::vector<RoiLevel> chosen;
  for (size_t i = 0; i < c.roi_levels.size(); ++i) {
    RoiLevel l = all.at(static_cast<size_t>(c.roi_levels[i] - 1));
    l.query_range = c.roi_query_ranges[i];
    chosen.push_back(l);
  }
  return chosen;
}

}  // namespace net

}  // namespace voxeld
