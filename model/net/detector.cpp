// The network's stages, the loss, checkpoints and inference. One of the two translation units with LibTorch.
#include "net/detector.h"

#include <malloc.h>
#include <omp.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "common/error.h"
#include "io/zip_archive.h"
#include "net/inference.h"
#include "net/stages.h"
#include "net/train_kernels.h"

#include <ATen/record_function.h>

namespace voxeld {

namespace net {

namespace {

// PyTorch's default: running statistics settle within a few dozen steps, which short CPU runs need (OpenPCDet's
// 0.01 takes ~500 steps, and an eval-mode network is wrong until then).
constexpr double kBatchNormMomentum = 0.1;

double ms_since(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
}

// Masked max over a voxel's points: padding is zero after masking and features are >= 0 after ReLU.
torch::Tensor masked_max(const torch::Tensor& x, const torch::Tensor& mask) {
  return std::get<0>((x * mask).max(1));  // (V, C)
}

}  // namespace

VoxelBatch make_voxel_batch(const std::vector<Voxels>& voxels, const DetectorConfig& c) {
  VoxelBatch b;
  b.batch_size = static_cast<int>(voxels.size());
  int64_t total = 0;
  for (const Voxels& v : voxels) total += v.num_voxels;
  const int64_t t = c.max_points_per_voxel;
  b.features = torch::zeros({total, t, 7});
  b.mask = torch::zeros({total, t, 1});
  b.coords = torch::zeros({total, 4}, torch::kInt64);
  auto m = b.mask.accessor<float, 3>();
  auto co = b.coords.accessor<int64_t, 2>();
  int64_t row = 0;
  for (size_t k = 0; k < voxels.size(); ++k) {
    const Voxels& v = voxels[k];
    std::memcpy(b.features.data_ptr<float>() + row * t * 7, v.features.data(), v.features.size() * sizeof(float));
    for (int i = 0; i < v.num_voxels; ++i, ++row) {
      for (int p = 0; p < v.num_points[static_cast<size_t>(i)]; ++p) m[row][p][0] = 1.0f;
      co[row][0] = static_cast<int64_t>(k);
      for (int a = 0; a < 3; ++a) co[row][a + 1] = v.coords[static_cast<size_t>(i) * 3 + static_cast<size_t>(a)];
    }
  }
  if (c.vfe == VfeKind::HandcraftedBev) {
    // Height maps (the highest point of each voxel, relative within its slice), the reflectance of each column's
    // highest point, and the column's point density: the classic hand-crafted BEV encoding.
    const auto g = c.grid();
    b.bev = torch::zeros({b.batch_size, g[2] + 2, g[1], g[0]});
    auto bev = b.bev.accessor<float, 4>();
    std::vector<float> column_top;
    for (size_t k = 0; k < voxels.size(); ++k) {
      const Voxels& v = voxels[k];
      column_top.assign(static_cast<size_t>(g[0]) * g[1], -1e9f);
      for (int i = 0; i < v.num_voxels; ++i) {
        const int z = v.coords[static_cast<size_t>(i) * 3], y = v.coords[static_cast<size_t>(i) * 3 + 1],
                  x = v.coords[static_cast<size_t>(i) * 3 + 2];
        const float* pts = &v.features[static_cast<size_t>(i) * static_cast<size_t>(t) * 7];
        for (int p = 0; p < v.num_points[static_cast<size_t>(i)]; ++p) {
          const float pz = pts[p * 7 + 2];
          const float slice = static_cast<float>((pz - (c.point_range[2] + z * c.voxel_size[2])) / c.voxel_size[2]);
          bev[static_cast<long>(k)][z][y][x] =
              std::max(bev[static_cast<long>(k)][z][y][x], std::clamp(slice, 0.0f, 1.0f));
          float& top = column_top[static_cast<size_t>(y) * g[0] + static_cast<size_t>(x)];
          if (pz > top) top = pz, bev[static_cast<long>(k)][g[2]][y][x] = pts[p * 7 + 3];
          bev[static_cast<long>(k)][g[2] + 1][y][x] += 1.0f;
        }
      }
    }
    auto density = b.bev.select(1, g[2] + 1);
    density.copy_(torch::clamp(torch::log1p(density) / std::log(64.0), 0, 1));
  }
  return b;
}

VoxelBatch VoxelBatch::to(const torch::Device& device) const {
  if (device.is_cpu()) return *this;
  VoxelBatch b = *this;
  b.features = features.to(device), b.mask = mask.to(device);
  if (bev.defined()) b.bev = bev.to(device);
  return b;
}

TargetBatch TargetBatch::to(const torch::Device& device) const {
  if (device.is_cpu()) return *this;
  return {labels.to(device), regression.to(device), direction.to(device)};
}

VfeLayerImpl::VfeLayerImpl(int in, int out) {
  linear = register_module("linear", torch::nn::Linear(torch::nn::LinearOptions(in, out / 2).bias(false)));
  norm = register_module(
      "norm", torch::nn::BatchNorm1d(torch::nn::BatchNorm1dOptions(out / 2).eps(1e-3).momentum(kBatchNormMomentum)));
}

torch::Tensor VfeLayerImpl::forward(const torch::Tensor& x, const torch::Tensor& mask) {
  const auto v = x.size(0), t = x.size(1);
  auto h = linear(x.reshape({v * t, x.size(2)}));
  h = torch::relu(norm(h)).reshape({v, t, h.size(1)}) * mask;  // (V, T, C/2); V may be 0 (an empty cloud)
  auto pooled = masked_max(h, mask).unsqueeze(1).expand({v, t, h.size(2)});
  return torch::cat({h, pooled}, 2) * mask;  // (V, T, C)
}

VoxelFeatureEncoderImpl::VoxelFeatureEncoderImpl(const DetectorConfig& c) {
  if (c.vfe == VfeKind::Mean) {
    mean = true;
    out_channels = 4;
    return;
  }
  int in = 7;
  const size_t count = c.vfe == VfeKind::Single ? 1 : c.vfe_channels.size();
  for (size_t i = 0; i < count; ++i) {
    layers->push_back(VfeLayer(in, c.vfe_channels[i]));
    in = c.vfe_channels[i];
  }
  register_module("layers", layers);
  final_linear =
      register_module("final_linear", torch::nn::Linear(torch::nn::LinearOptions(in, c.vfe_out).bias(false)));
  final_norm = register_module(
      "final_norm",
      torch::nn::BatchNorm1d(torch::nn::BatchNorm1dOptions(c.vfe_out).eps(1e-3).momentum(kBatchNormMomentum)));
  out_channels = c.vfe_out;
}

VfeOutput VoxelFeatureEncoderImpl::forward(const VoxelBatch& batch) {
  if (mean) {
    const auto count = batch.mask.sum(1).clamp_min(1);                      // (V, 1)
    return {(batch.features.narrow(2, 0, 4) * batch.mask).sum(1) / count};  // (V, 4)
  }
  torch::Tensor x = batch.features;
  for (const auto& layer : *layers) x = layer->as<VfeLayer>()->forward(x, batch.mask);
  const auto v = x.size(0), t = x.size(1);
  auto h = torch::relu(final_norm(final_linear(x.reshape({v * t, x.size(2)}))));  // (V T, C_out)
  return {masked_max(h.reshape({v, t, h.size(1)}), batch.mask)};
}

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

Backbone2dImpl::Backbone2dImpl(const DetectorConfig& c, int in) {
  for (size_t b = 0; b < c.rpn_layers.size(); ++b) {
    torch::nn::Sequential block;
    const int f = c.rpn_filters[b];
    for (int l = 0; l < c.rpn_layers[b]; ++l) {
      block->push_back(torch::nn::Conv2d(torch::nn::Conv2dOptions(l == 0 ? in : f, f, 3)
                                             .stride(l == 0 ? c.rpn_strides[b] : 1)
                                             .padding(1)
                                             .bias(false)));
      block->push_back(torch::nn::BatchNorm2d(torch::nn::BatchNorm2dOptions(f).eps(1e-3).momentum(kBatchNormMomentum)));
      block->push_back(torch::nn::ReLU());
    }
    blocks->push_back(block);
    const int up = c.rpn_upsample_strides[b];
    torch::nn::Sequential deblock;
    deblock->push_back(torch::nn::ConvTranspose2d(
        torch::nn::ConvTranspose2dOptions(f, c.rpn_upsample_filters[b], up).stride(up).bias(false)));
    deblock->push_back(torch::nn::BatchNorm2d(
        torch::nn::BatchNorm2dOptions(c.rpn_upsample_filters[b]).eps(1e-3).momentum(kBatchNormMomentum)));
    deblock->push_back(torch::nn::ReLU());
    deblocks->push_back(deblock);
    out_channels += c.rpn_upsample_filters[b];
    in = f;
  }
  register_module("blocks", blocks);
  register_module("deblocks", deblocks);
}

Backbone2dOutput Backbone2dImpl::forward(const BevMap& bev) {
  std::vector<torch::Tensor> ups;
  torch::Tensor x = bev.map;
  for (size_t b = 0; b < blocks->size(); ++b) {
    x = blocks[b]->as<torch::nn::Sequential>()->forward(x);
    ups.push_back(deblocks[b]->as<torch::nn::Sequential>()->forward(x));
  }
  return {torch::cat(ups, 1)};
}

DenseHeadImpl::DenseHeadImpl(const DetectorConfig& c, int in, int a) : per_location(a) {
  cls = register_module("cls", torch::nn::Conv2d(torch::nn::Conv2dOptions(in, a, 1)));
  reg = register_module("reg", torch::nn::Conv2d(torch::nn::Conv2dOptions(in, a * 7, 1)));
  if (c.direction_classifier) dir = register_module("dir", torch::nn::Conv2d(torch::nn::Conv2dOptions(in, a * 2, 1)));
  // A prior of 1% foreground, so the first steps are not swamped by the negatives (RetinaNet's initialisation).
  torch::NoGradGuard no_grad;
  cls->bias.fill_(-std::log((1 - 0.01) / 0.01));
  torch::nn::init::normal_(reg->weight, 0, 0.001);
  reg->bias.zero_();
}

HeadOutput DenseHeadImpl::forward(const Backbone2dOutput& f) {
  const auto b = f.features.size(0);
  HeadOutput out;
  out.cls = cls(f.features).permute({0, 2, 3, 1}).reshape({b, -1});              // (B, H'W'A)
  out.reg = reg(f.features).permute({0, 2, 3, 1}).reshape({b, -1, 7});           // (B, H'W'A, 7)
  if (dir) out.dir = dir(f.features).permute({0, 2, 3, 1}).reshape({b, -1, 2});  // (B, H'W'A, 2)
  return out;
}

VoxelNetImpl::VoxelNetImpl(const DetectorConfig& c, int a) : config(c) {
  int bev_channels;
  if (c.vfe == VfeKind::HandcraftedBev) {
    bev_channels = c.grid()[2] + 2;
  } else {
    vfe = register_module("vfe", VoxelFeatureEncoder(c));
    if (c.middle == MiddleKind::Sparse) {
      backbone_3d_sparse = register_module("backbone_3d", MiddleSparse(c, vfe->out_channels));
      bev_channels = backbone_3d_sparse->out_channels * backbone_3d_sparse->out_depth;
    } else {
      backbone_3d = register_module("backbone_3d", MiddleConv3d(c, vfe->out_channels));
      bev_channels = backbone_3d->out_channels * backbone_3d->out_depth;
    }
  }
  backbone_2d = register_module("backbone_2d", Backbone2d(c, bev_channels));
  dense_head = register_module("dense_head", DenseHead(c, backbone_2d->out_channels, a));
  if (c.roi_head) {
    RoiHeadOptions o;
    o.grid = c.roi_grid;
    o.max_neighbours = c.roi_max_neighbours;
    o.max_pool = c.roi_max_pool;
    o.mlp = c.roi_mlp;
    o.fc = c.roi_fc;
    o.dropout = c.roi_dropout;
    roi_head = register_module("roi_head", RoiHead(roi_levels_of(c), o));
  }
}

void VoxelNetImpl::set_fused_training(bool on) {
  if (roi_head) roi_head->fused_training = on;
  if (backbone_3d_sparse) {
    for (const auto& level : backbone_3d_sparse->levels)
      for (const auto& block : *level) block->as<SparseConvBlock>()->fused_training = on;
    if (backbone_3d_sparse->conv_out) backbone_3d_sparse->conv_out->fused_training = on;
  }
}

RoiHeadOutput VoxelNetImpl::second_stage(const FirstStageOutput& first, const torch::Tensor& rois,
                                         const torch::Tensor& roi_batch) {
  if (!roi_head) throw invalid_input("second stage: the config has no roi_head");
  return roi_head->forward(first.levels, rois, roi_batch);
}

FirstStageOutput VoxelNetImpl::forward(const VoxelBatch& batch, std::array<double, 4>* ms) {
  return forward_with(batch, ms,
                      {[&](const VoxelBatch& b) { return vfe(b); },
                       [&](const VfeOutput& f, const VoxelBatch& b) {
                         return backbone_3d_sparse ? backbone_3d_sparse(f, b) : backbone_3d(f, b);
                       },
                       [&](const BevMap& bev) { return backbone_2d(bev); }});
}

FirstStageOutput VoxelNetImpl::forward_with(const VoxelBatch& batch, std::array<double, 4>* ms, const Stages& stages) {
  auto t = std::chrono::steady_clock::now();
  FirstStageOutput result;
  BevMap bev;
  if (config.vfe == VfeKind::HandcraftedBev) {
    bev.map = batch.bev;
    if (ms) (*ms)[0] = 0, (*ms)[1] = ms_since(t);
  } else {
    const VfeOutput features = [&] {
      RECORD_FUNCTION("voxeld::vfe", c10::ArrayRef<c10::IValue>{});
      return stages.vfe(batch);
    }();
    if (ms) (*ms)[0] = ms_since(t);
    t = std::chrono::steady_clock::now();
    const Backbone3dOutput volume = [&] {
      RECORD_FUNCTION("voxeld::backbone_3d", c10::ArrayRef<c10::IValue>{});
      return stages.backbone_3d(features, batch);
    }();
    // map_to_bev: fold the height axis into channels.
    const auto& v = volume.volume;
    bev.map = v.reshape({v.size(0), v.size(1) * v.size(2), v.size(3), v.size(4)});
    if (config.roi_head) {
      for (int l : config.roi_levels) result.levels.push_back(volume.levels.at(static_cast<size_t>(l - 1)));
    }
    if (ms) (*ms)[1] = ms_since(t);
  }
  t = std::chrono::steady_clock::now();
  const Backbone2dOutput features = [&] {
    RECORD_FUNCTION("voxeld::backbone_2d", c10::ArrayRef<c10::IValue>{});
    return stages.backbone_2d(bev);
  }();
  if (ms) (*ms)[2] = ms_since(t);
  t = std::chrono::steady_clock::now();
  result.head = dense_head(features);
  if (ms) (*ms)[3] = ms_since(t);
  return result;
}

TargetBatch make_target_batch(const std::vector<AnchorTargets>& targets) {
  const auto b = static_cast<int64_t>(targets.size());
  const auto n = static_cast<int64_t>(targets.front().labels.size());
  TargetBatch t;
  t.labels = torch::empty({b, n}, torch::kInt64);
  t.direction = torch::empty({b, n}, torch::kInt64);
  t.regression = torch::empty({b, n, 7});
  for (int64_t k = 0; k < b; ++k) {
    const AnchorTargets& a = targets[static_cast<size_t>(k)];
    int64_t* labels = t.labels.data_ptr<int64_t>() + k * n;
    int64_t* dir = t.direction.data_ptr<int64_t>() + k * n;
    for (int64_t i = 0; i < n; ++i)
      labels[i] = a.labels[static_cast<size_t>(i)], dir[i] = a.direction[static_cast<size_t>(i)];
    std::memcpy(t.regression.data_ptr<float>() + k * n * 7, a.regression.data(), a.regression.size() * sizeof(float));
  }
  return t;
}

Losses compute_losses(const DetectorConfig& c, const HeadOutput& out, const TargetBatch& t, const CountSum& sum) {
  Losses l;
  const auto pos = t.labels.eq(1), neg = t.labels.eq(0);
  const auto num_pos = pos.sum().item<int64_t>();
  const auto num_neg = neg.sum().item<int64_t>();
  l.positives = static_cast<int>(num_pos);
  // What the means divide by: this batch's counts, or in data-parallel training the global batch's (every rank's
  // loss its share of the global one, so the ranks' gradients sum to the global batch's).
  double all_pos = static_cast<double>(num_pos), all_neg = static_cast<double>(num_neg);
  if (sum) {
    const std::vector<double> counts = sum({all_pos, all_neg});
    all_pos = counts[0], all_neg = counts[1];
  }
  const double pos_divisor = std::max(1.0, all_pos), neg_divisor = std::max(1.0, all_neg);
  const auto logits_pos = out.cls.masked_select(pos), logits_neg = out.cls.masked_select(neg);
  torch::Tensor pos_cls, neg_cls;
  if (c.loss == LossKind::Paper) {
    // Means over positives and over negatives, weighted 1.5 and 1.0 (the seed's loss).
    pos_cls = num_pos > 0 ? torch::binary_cross_entropy_with_logits(logits_pos, torch::ones_like(logits_pos), {}, {},
                                                                    torch::Reduction::Sum) /
                                pos_divisor
                          : out.cls.sum() * 0;
    neg_cls = num_neg > 0 ? torch::binary_cross_entropy_with_logits(logits_neg, torch::zeros_like(logits_neg), {}, {},
                                                                    torch::Reduction::Sum) /
                                neg_divisor
                          : out.cls.sum() * 0;
  } else {
    // Sigmoid focal loss, summed and normalised by the number of positives (RetinaNet, SECOND).
    auto focal = [&](const torch::Tensor& logits, double target) {
      const auto p = torch::sigmoid(logits);
      const auto pt = target > 0 ? p : 1 - p;
      const double alpha = target > 0 ? c.focal_alpha : 1 - c.focal_alpha;
      const auto ce = torch::binary_cross_entropy_with_logits(logits, torch::full_like(logits, target), {}, {},
                                                              torch::Reduction::None);
      return (alpha * torch::pow(1 - pt, c.focal_gamma) * ce).sum() / pos_divisor;
    };
    pos_cls = focal(logits_pos, 1.0);
    neg_cls = focal(logits_neg, 0.0);
  }
  torch::Tensor reg = out.reg.sum() * 0, dir = out.reg.sum() * 0;
  if (num_pos > 0) {
    auto pred = out.reg.index({pos});         // (P, 7)
    auto target = t.regression.index({pos});  // (P, 7)
    if (c.direction_classifier) {
      // sin(a - b) = sin a cos b - cos a sin b: the angle residual without its pi ambiguity (SECOND).
      const auto a = pred.select(1, 6), b = target.select(1, 6);
      pred = torch::cat({pred.narrow(1, 0, 6), (torch::sin(a) * torch::cos(b)).unsqueeze(1)}, 1);
      target = torch::cat({target.narrow(1, 0, 6), (torch::cos(a) * torch::sin(b)).unsqueeze(1)}, 1);
    }
    // SmoothL1 with beta 1/9 (sigma 3), summed over the 7 residuals, averaged over positives.
    reg = torch::smooth_l1_loss(pred, target, torch::Reduction::Sum, 1.0 / 9.0) / pos_divisor;
    if (c.direction_classifier && out.dir.defined()) {
      dir = torch::nn::functional::cross_entropy(
                out.dir.index({pos}), t.direction.index({pos}),
                torch::nn::functional::CrossEntropyFuncOptions().reduction(torch::kSum)) /
            pos_divisor;
    }
  }
  l.total = c.weight_positive * pos_cls + c.weight_negative * neg_cls + c.weight_regression * reg +
            (c.direction_classifier ? c.weight_direction * dir : dir * 0);
  l.positive_cls = pos_cls.item<double>();
  l.negative_cls = neg_cls.item<double>();
  l.regression = reg.item<double>();
  l.direction = dir.item<double>();
  return l;
}

}  // namespace net

void set_compute_threads(int threads) {
  // Keep freed tensor memory in the heap: by default glibc returns every block over 128 KB to the OS and faults
  // it in again on the next forward pass, which cost 4x the network's own time (342 vs 78 ms a frame).
  mallopt(M_MMAP_THRESHOLD, 32 * 1024 * 1024);
  mallopt(M_TRIM_THRESHOLD, 512 * 1024 * 1024);
  torch::set_num_threads(std::max(1, threads));
  omp_set_num_threads(std::max(1, threads));
}

Detector::Detector(const DetectorConfig& config, uint64_t seed) {
  config.validate();
  torch::manual_seed(seed);
  impl_ = std::make_unique<Impl>(config);
}

Detector::~Detector() = default;

const DetectorConfig& Detector::config() const {
  return impl_->config;
}
const AnchorSet& Detector::anchors() const {
  return impl_->anchors;
}

namespace {

torch::Device parse_device(const std::string& name) {
  torch::Device device = torch::kCPU;
  if (name == "cuda" || name.rfind("cuda:", 0) == 0) {
    long index = 0;
    if (name.size() > 5) {
      char* end = nullptr;
      index = std::strtol(name.c_str() + 5, &end, 10);
      if (*end != '\0' || index < 0 || index > 1023) throw invalid_input("--device '" + name + "': expected cuda:N");
    } else if (name.size() == 5) {
      throw invalid_input("--device '" + name + "': expected cuda:N");
    }
    if (!torch::cuda::is_available()) {
      throw Error(Error::Kind::Unsupported, "--device " + name +
                                                ": this voxeld's LibTorch has no CUDA or sees no GPU (Debian's "
                                                "libtorch-dev is a CPU build); use --device cpu");
    }
    if (index >= static_cast<long>(torch::cuda::device_count())) {
      throw Error(Error::Kind::Unsupported,
                  "--device " + name + ": LibTorch sees " + std::to_string(torch::cuda::device_count()) + " GPU(s)");
    }
    device = torch::Device(torch::kCUDA, static_cast<c10::DeviceIndex>(index));
  } else if (name != "cpu") {
    throw invalid_input("--device '" + name + "': expected cpu, cuda or cuda:N");
  }
  return device;
}

}  // namespace

void Detector::check_device(const std::string& name) {
  parse_device(name);
}

void Detector::set_device(const std::string& name) {
  const torch::Device device = parse_device(name);
  impl_->device = device;
  impl_->network->to(device);
  impl_->plan.reset();  // the plan is the CPU's; it is built again (or skipped) on the next detection
}

std::string Detector::device() const {
  return impl_->device.str();
}

int64_t Detector::parameter_count() const {
  int64_t n = 0;
  for (const auto& p : impl_->network->parameters()) n += p.numel();
  return n;
}

namespace {

torch::Tensor string_tensor(const std::string& s) {
  auto t = torch::empty({static_cast<int64_t>(s.size())}, torch::kUInt8);
  std::memcpy(t.data_ptr<uint8_t>(), s.data(), s.size());
  return t;
}

std::string tensor_string(const torch::Tensor& t) {
  return std::string(reinterpret_cast<const char*>(t.data_ptr<uint8_t>()), static_cast<size_t>(t.numel()));
}

}  // namespace

void Detector::save(const std::string& path, const CheckpointMeta& meta, bool half_weights) const {
  torch::serialize::OutputArchive archive;
  archive.write("voxeld_format_version", torch::tensor({static_cast<int64_t>(kCheckpointFormatVersion)}));
  archive.write("voxeld_config", string_tensor(format_config(impl_->config)));
  archive.write("voxeld_notes", string_tensor(meta.notes));
  archive.write("voxeld_progress", torch::tensor({static_cast<int64_t>(meta.epoch), static_cast<int64_t>(meta.step),
                                                  static_cast<int64_t>(meta.world_size)}));
  // From the CPU whatever the device: a checkpoint loads on any machine.
  for (const auto& p : impl_->network->named_parameters()) {
    const torch::Tensor cpu = p.value().detach().to(torch::kCPU);
    archive.write("param." + p.key(), half_weights ? cpu.to(torch::kHalf) : cpu);
  }
  for (const auto& b : impl_->network->named_buffers()) archive.write("buffer." + b.key(), b.value().to(torch::kCPU));
  const std::string tmp = path + ".tmp";
  try {
    archive.save_to(tmp);
  } catch (const c10::Error& e) {
    throw io_error(tmp + ": cannot write checkpoint: " + e.what_without_backtrace());
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) throw io_error(path + ": cannot rename checkpoint into place: " + ec.message());
}

std::unique_ptr<Detector> Detector::load(const std::string& path, CheckpointMeta* meta) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) throw not_found(path + ": no such checkpoint");
  // Every record's bytes against its CRC-32 before LibTorch unpickles anything: it trusts sizes it reads there.
  verify_zip_archive(path);
  try {
    return load_verified(path, meta);
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {
    // A damaged archive whose records still match their checksums (written so): a clear error, never a 500.
    throw invalid_input(path + ": not a loadable voxeld checkpoint (" + std::string(e.what()).substr(0, 200) + ")");
  }
}

std::unique_ptr<Detector> Detector::load_verified(const std::string& path, CheckpointMeta* meta) {
  torch::serialize::InputArchive archive;
  try {
    archive.load_from(path);
  } catch (const c10::Error& e) {
    throw invalid_input(path + ": damaged or not a voxeld checkpoint (" +
                        std::string(e.what_without_backtrace()).substr(0, 200) + ")");
  }
  torch::Tensor version, config_text, notes, progress;
  try {
    archive.read("voxeld_format_version", version);
    archive.read("voxeld_config", config_text);
  } catch (const c10::Error&) {
    throw invalid_input(path + ": not a voxeld checkpoint (no format version or config)");
  }
  if (version.item<int64_t>() != kCheckpointFormatVersion) {
    throw invalid_input(path + ": checkpoint format version " + std::to_string(version.item<int64_t>()) +
                        ", this voxeld reads version " + std::to_string(kCheckpointFormatVersion));
  }
  const DetectorConfig config = parse_config(tensor_string(config_text), path + " (embedded config)");
  auto detector = std::make_unique<Detector>(config);
  torch::NoGradGuard no_grad;
  // Weights and buffers alike: present, of the shape the embedded config builds.
  auto restore = [&](const std::string& kind, const std::string& key, torch::Tensor& target) {
    torch::Tensor stored;
    try {
      archive.read(kind + "." + key, stored);
    } catch (const c10::Error&) {
      throw invalid_input(path + ": " + kind + " " + key + " missing: the checkpoint does not match its config");
    }
    if (stored.sizes() != target.sizes()) {
      throw invalid_input(path + ": " + kind + " " + key + " has shape " + c10::str(stored.sizes()) +
                          ", the config needs " + c10::str(target.sizes()));
    }
    target.copy_(stored);
  };
  for (auto& p : detector->impl_->network->named_parameters()) restore("param", p.key(), p.value());
  for (auto& b : detector->impl_->network->named_buffers()) restore("buffer", b.key(), b.value());
  if (meta != nullptr) {
    try {
      archive.read("voxeld_notes", notes);
      archive.read("voxeld_progress", progress);
      meta->notes = tensor_string(notes);
      meta->epoch = static_cast<int>(progress[0].item<int64_t>());
      meta->step = static_cast<long>(progress[1].item<int64_t>());
      // Checkpoints from before data-parallel training hold two numbers: one rank.
      meta->world_size = progress.numel() > 2 ? static_cast<int>(progress[2].item<int64_t>()) : 1;
    } catch (const c10::Error&) {
      throw invalid_input(path + ": checkpoint without its notes or progress");
    }
  }
  return detector;
}

std::vector<Detection> net::decode_detections(const DetectorConfig& c, const AnchorSet& anchors, const HeadOutput& out,
                                              int64_t batch_index) {
  const auto scores = torch::sigmoid(out.cls[batch_index]).to(torch::kCPU).contiguous();  // (N,)
  const auto n = scores.size(0);
  const float* s = scores.data_ptr<float>();
  std::vector<int64_t> candidates;
  for (int64_t i = 0; i < n; ++i)
    if (s[i] >= c.score_threshold) candidates.push_back(i);
  // The nms_pre best.
  if (static_cast<int>(candidates.size()) > c.nms_pre) {
    std::partial_sort(candidates.begin(), candidates.begin() + c.nms_pre, candidates.end(),
                      [&](int64_t a, int64_t b) { return s[a] > s[b]; });
    candidates.resize(static_cast<size_t>(c.nms_pre));
  }
  const auto reg = out.reg[batch_index].to(torch::kCPU).contiguous();
  const float* r = reg.data_ptr<float>();
  torch::Tensor dir;  // (N,) int64
  if (out.dir.defined()) dir = out.dir[batch_index].argmax(1).to(torch::kCPU).contiguous();
  const int64_t* d = dir.defined() ? dir.data_ptr<int64_t>() : nullptr;
  std::vector<ScoredBox> boxes;
  for (int64_t i : candidates) {
    std::array<float, 7> delta;
    std::copy(r + i * 7, r + i * 7 + 7, delta.begin());
    Box3D box = decode_box(delta, anchors.boxes[static_cast<size_t>(i)]);
    if (d != nullptr) box.heading = resolve_heading(box.heading, static_cast<int>(d[i]));
    boxes.push_back({box, s[i], anchors.class_of[static_cast<size_t>(i)]});
  }
  std::vector<Detection> detections;
  for (const ScoredBox& b : rotated_nms(std::move(boxes), c.nms_iou, c.nms_post)) {
    detections.push_back({b.box, b.class_index, c.classes[static_cast<size_t>(b.class_index)].name, b.score});
  }
  return detections;
}

std::vector<Detection> net::proposals_of(const DetectorConfig& c, const AnchorSet& anchors, const HeadOutput& out,
                                         int64_t batch_index, const DetectorConfig::Proposals& settings) {
  torch::NoGradGuard no_grad;
  HeadOutput detached{out.cls.detach(), out.reg.detach(), out.dir.defined() ? out.dir.detach() : torch::Tensor()};
  DetectorConfig p = c;
  p.score_threshold = 0, p.nms_pre = settings.pre, p.nms_iou = settings.nms_iou, p.nms_post = settings.post;
  return decode_detections(p, anchors, detached, batch_index);
}

net::RoiBatch net::roi_batch_of(const std::vector<std::vector<Box3D>>& rois_per_frame) {
  std::vector<float> boxes;
  std::vector<int64_t> frames;
  for (size_t f = 0; f < rois_per_frame.size(); ++f) {
    for (const Box3D& b : rois_per_frame[f]) {
      for (double v : b.as_array()) boxes.push_back(static_cast<float>(v));
      frames.push_back(static_cast<int64_t>(f));
    }
  }
  const auto r = static_cast<int64_t>(frames.size());
  return {torch::from_blob(boxes.data(), {r, 7}, torch::kFloat32).clone(),
          torch::from_blob(frames.data(), {r}, torch::kInt64).clone()};
}

std::vector<Detection> net::refine_detections(const DetectorConfig& c, const std::vector<Detection>& proposals,
                                              const RoiHeadOutput& out, int64_t first_row) {
  const auto n = static_cast<int64_t>(proposals.size());
  if (n == 0) return {};
  const auto scores = torch::sigmoid(out.confidence.narrow(0, first_row, n)).to(torch::kCPU).contiguous();   // (n,)
  const auto residual = out.residual.narrow(0, first_row, n).to(torch::kCPU, torch::kFloat32).contiguous();  // (n, 7)
  const float* s = scores.data_ptr<float>();
  const float* r = residual.data_ptr<float>();
  std::vector<ScoredBox> boxes;
  for (int64_t i = 0; i < n; ++i) {
    if (!(s[i] >= c.score_threshold)) continue;
    std::array<float, 7> delta;
    std::copy(r + i * 7, r + i * 7 + 7, delta.begin());
    const Detection& p = proposals[static_cast<size_t>(i)];
    boxes.push_back({decode_roi_residual(p.box, delta), s[i], p.class_index});
  }
  std::vector<Detection> detections;
  for (const ScoredBox& b : rotated_nms(std::move(boxes), c.nms_iou, c.nms_post)) {
    detections.push_back({b.box, b.class_index, c.classes[static_cast<size_t>(b.class_index)].name, b.score});
  }
  return detections;
}

net::RoiLosses net::second_stage_losses(VoxelNetImpl& network, const AnchorSet& anchors, const FirstStageOutput& first,
                                        const std::vector<FrameBoxes>& gt_boxes, std::vector<sim::Rng>& frame_rngs,
                                        const CountSum& sum) {
  const DetectorConfig& c = network.config;
  if (frame_rngs.size() != gt_boxes.size()) throw invalid_input("second stage losses: one random stream a frame");
  RoiSampling sampling;
  sampling.rois_per_frame = c.roi_per_frame;
  sampling.fg_fraction = c.roi_fg_fraction;
  sampling.reg_fg_iou = c.roi_fg_iou;
  sampling.cls_bg_iou = c.roi_confidence_iou[0];
  sampling.cls_fg_iou = c.roi_confidence_iou[1];
  sampling.hard_bg_iou = c.roi_hard_bg_iou;
  std::vector<RoiTarget> targets;
  std::vector<std::vector<Box3D>> rois(gt_boxes.size());
  for (size_t f = 0; f < gt_boxes.size(); ++f) {
    RECORD_FUNCTION("voxeld::proposals_and_sampling", c10::ArrayRef<c10::IValue>{});
    std::vector<Box3D> proposals;
    for (const Detection& d : proposals_of(c, anchors, first.head, static_cast<int64_t>(f), c.proposals_train))
      proposals.push_back(d.box);
    // Each frame its own stream: the RoIs a frame samples do not depend on the frames batched with it.
    auto sampled = sample_roi_targets(proposals, gt_boxes[f].objects, sampling, frame_rngs[f], gt_boxes[f].ignored);
    for (RoiTarget& t : sampled) {
      rois[f].push_back(t.roi);
      targets.push_back(std::move(t));
    }
  }
  RoiLossCounts counts;
  counts.rois = static_cast<double>(targets.size());
  for (const RoiTarget& t : targets) counts.foreground += t.regress ? 1 : 0;
  if (sum) {  // on every rank, RoIs or none
    const std::vector<double> all = sum({counts.rois, counts.foreground});
    counts.rois = all[0], counts.foreground = all[1];
  }
  if (targets.empty()) {
    RoiLosses none;
    none.total = torch::zeros({});
    return none;
  }
  const RoiBatch batch = roi_batch_of(rois);
  RECORD_FUNCTION("voxeld::roi_head", c10::ArrayRef<c10::IValue>{});
  const RoiHeadOutput out = network.second_stage(first, batch.rois, batch.batch);
  return roi_losses(out, targets, c.weight_roi_confidence, c.weight_roi_regression, c.weight_roi_corner, &counts);
}

net::Losses net::detector_losses(VoxelNetImpl& network, const AnchorSet& anchors, const FirstStageOutput& out,
                                 const TargetBatch& targets, const std::vector<FrameBoxes>& gt_boxes,
                                 std::vector<sim::Rng>& frame_rngs, const CountSum& sum) {
  Losses l = compute_losses(network.config, out.head, targets, sum);
  if (network.config.roi_head) {
    const RoiLosses roi = second_stage_losses(network, anchors, out, gt_boxes, frame_rngs, sum);
    l.total = l.total + roi.total;
    l.roi_confidence = roi.confidence, l.roi_regression = roi.regression;
  }
  return l;
}

std::vector<net::FrameBoxes> net::class_boxes(const std::vector<std::vector<GroundTruth>>& gt) {
  std::vector<FrameBoxes> boxes(gt.size());
  for (size_t i = 0; i < gt.size(); ++i)
    for (const GroundTruth& g : gt[i]) (g.class_index >= 0 ? boxes[i].objects : boxes[i].ignored).push_back(g.box);
  return boxes;
}

double network_gflops(const DetectorConfig& c, int voxels) {
  const auto g = c.grid();
  double flops = 0;
  if (c.vfe != VfeKind::HandcraftedBev) {
    const double rows = static_cast<double>(voxels) * c.max_points_per_voxel;
    int in = 7;
    const size_t layers = c.vfe == VfeKind::Single ? 1 : c.vfe_channels.size();
    for (size_t i = 0; i < layers; ++i) flops += 2 * rows * in * (c.vfe_channels[i] / 2), in = c.vfe_channels[i];
    flops += 2 * rows * in * c.vfe_out;
  }
  int channels, depth = g[2];
  const double plane = static_cast<double>(g[0]) * g[1];
  if (c.vfe == VfeKind::HandcraftedBev) {
    channels = g[2] + 2, depth = 1;
  } else if (c.middle == MiddleKind::Conv3d) {
    int cin = c.vfe_out;
    const int strides[3] = {2, 1, 2}, pads[3] = {1, 0, 1};
    for (int k = 0; k < 3; ++k) {
      depth = (depth + 2 * pads[k] - 3) / strides[k] + 1;
      flops += 2.0 * depth * plane * cin * c.middle_channels[static_cast<size_t>(k)] * 27;
      cin = c.middle_channels[static_cast<size_t>(k)];
    }
    channels = cin;
  } else if (c.middle == MiddleKind::Sparse) {
    // Work at the active sites only: counted as if every level kept the voxel count (an upper bound; the strided
    // levels merge sites) and every kernel offset found a neighbour (submanifold: fewer).
    const auto& m = c.middle_channels;
    const double v = voxels;
    int cin = c.vfe == VfeKind::Mean ? 4 : c.vfe_out;
    for (size_t k = 0; k < m.size(); ++k) {
      flops += 2.0 * v * 27 * (cin * m[k] + (c.middle_subm - (k == 0 ? 1 : 0)) * m[k] * m[k]);
      cin = m[k];
      if (k > 0) depth = (depth - 1) / 2 + 1;
    }
    channels = m.back();
    if (c.middle_out > 0) {
      flops += 2.0 * v * 3 * m.back() * c.middle_out;
      channels = c.middle_out;
      depth = (depth - 3) / 2 + 1;
    }
  } else {
    channels = c.vfe_out;
  }
  int in = channels * depth, stride = c.bev_stride(), concat = 0;
  for (size_t b = 0; b < c.rpn_layers.size(); ++b) {
    stride *= c.rpn_strides[b];
    const double cells = plane / (static_cast<double>(stride) * stride);
    const int f = c.rpn_filters[b];
    flops += 2.0 * cells * in * f * 9 + 2.0 * cells * f * f * 9 * (c.rpn_layers[b] - 1);
    const int up = c.rpn_upsample_strides[b];
    flops += 2.0 * cells * f * c.rpn_upsample_filters[b] * up * up;
    concat += c.rpn_upsample_filters[b];
    in = f;
  }
  const double head_cells = plane / (static_cast<double>(c.feature_stride()) * c.feature_stride());
  const int anchors = static_cast<int>(c.classes.size() * c.anchor_rotations.size());
  flops += 2.0 * head_cells * concat * anchors * (1 + 7 + (c.direction_classifier ? 2 : 0));
  if (c.roi_head) {
    // The RoI head on proposals_test.post RoIs, every grid point with all its neighbours (an upper bound).
    const double points = static_cast<double>(c.proposals_test.post) * c.roi_grid * c.roi_grid * c.roi_grid;
    for (const net::RoiLevel& l : net::roi_levels_of(c))
      flops += 2.0 * points * c.roi_max_neighbours * ((3 + l.channels) * c.roi_mlp + c.roi_mlp * c.roi_mlp);
    double in_fc = points / c.proposals_test.post * c.roi_mlp * static_cast<double>(c.roi_levels.size());
    for (int w : c.roi_fc) flops += 2.0 * c.proposals_test.post * in_fc * w, in_fc = w;
    flops += 2.0 * c.proposals_test.post * in_fc * 8;
  }
  return flops / 1e9;
}

double measure_conv_gflops() {
  torch::NoGradGuard no_grad;
  auto conv = torch::nn::Conv2d(torch::nn::Conv2dOptions(64, 64, 3).padding(1).bias(false));
  const auto x = torch::randn({2, 64, 128, 128});
  conv->forward(x);
  const auto start = std::chrono::steady_clock::now();
  const int runs = 10;
  for (int i = 0; i < runs; ++i) conv->forward(x);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() / runs;
  return 2.0 * 2 * 128 * 128 * 64 * 64 * 9 / seconds / 1e9;
}

int Detector::last_voxel_count() const {
  return impl_->last_voxels;
}

double Detector::benchmark_train_step(const std::vector<PointCloud>& points,
                                      const std::vector<std::vector<GroundTruth>>& gt) {
  auto& net = impl_->network;
  net->train();
  std::vector<Voxels> voxels;
  std::vector<AnchorTargets> targets;
  for (size_t i = 0; i < points.size(); ++i) {
    voxels.push_back(impl_->voxelizer.voxelize(points[i], true, i));
    targets.push_back(assign_targets(impl_->config, impl_->anchors, gt[i]));
  }
  torch::optim::SGD sgd(net->parameters(), torch::optim::SGDOptions(1e-4));
  sgd.zero_grad();
  const auto out = net->forward(net::make_voxel_batch(voxels, impl_->config));
  std::vector<sim::Rng> rngs;
  for (size_t i = 0; i < points.size(); ++i) rngs.push_back(sim::Rng::stream(1, i));
  const net::Losses l =
      net::detector_losses(*net, impl_->anchors, out, net::make_target_batch(targets), net::class_boxes(gt), rngs);
  l.total.backward();
  sgd.step();
  return l.total.item<double>();
}

std::vector<Detection> Detector::detect(const PointCloud& points, StageTimes* times, const DetectOptions& options) {
  return detect_batch({&points}, {options}, times)[0];
}

std::vector<std::vector<Detection>> Detector::detect_batch(const std::vector<const PointCloud*>& clouds,
                                                           const std::vector<DetectOptions>& options,
                                                           StageTimes* times) {
  if (clouds.empty() || clouds.size() != options.size())
    throw invalid_input("detect_batch: one DetectOptions a cloud, at least one cloud");
  torch::NoGradGuard no_grad;
  impl_->network->eval();
  auto t = std::chrono::steady_clock::now();
  std::vector<Voxels> voxels;
  for (const PointCloud* cloud : clouds) voxels.push_back(impl_->voxelizer.voxelize(*cloud, false, 0));
  impl_->last_voxels = voxels.back().num_voxels;
  const net::VoxelBatch batch = net::make_voxel_batch(voxels, impl_->config).to(impl_->device);
  const double voxelize_ms = net::ms_since(t);
  std::array<double, 4> stage{};
  // The folded, fused inference plan unless a cloud asks for the reference modules (or the weights are not
  // float32 on the CPU); built again whenever the weights have changed since it was built.
  const bool reference =
      std::any_of(options.begin(), options.end(), [](const DetectOptions& o) { return o.reference; }) ||
      !net::InferencePlan::supports(*impl_->network);
  if (!reference && (!impl_->plan || !impl_->plan->matches(*impl_->network)))
    impl_->plan = std::make_shared<net::InferencePlan>(*impl_->network);
  const net::FirstStageOutput out =
      reference ? impl_->network->forward(batch, &stage) : impl_->plan->forward(batch, &stage);
  t = std::chrono::steady_clock::now();
  const DetectorConfig& model = impl_->config;
  std::vector<DetectorConfig> configs(clouds.size(), model);  // each cloud's post-processing settings
  std::vector<std::vector<Detection>> detections(clouds.size());
  std::vector<std::vector<Detection>> proposals(clouds.size());
  bool refine = false;  // some cloud goes through the second stage
  for (size_t i = 0; i < clouds.size(); ++i) {
    DetectorConfig& c = configs[i];
    if (options[i].score_threshold >= 0) c.score_threshold = options[i].score_threshold;
    if (options[i].nms_iou >= 0) c.nms_iou = options[i].nms_iou;
    const auto frame = static_cast<int64_t>(i);
    if (model.roi_head && !options[i].first_stage_only) {
      proposals[i] = net::proposals_of(c, impl_->anchors, out.head, frame, model.proposals_test);
      refine = true;
    } else {
      detections[i] = decode_detections(c, impl_->anchors, out.head, frame);
    }
  }
  double post_ms = net::ms_since(t), roi_ms = 0;
  if (refine) {
    t = std::chrono::steady_clock::now();
    std::vector<std::vector<Box3D>> rois(clouds.size());
    for (size_t i = 0; i < clouds.size(); ++i)
      for (const Detection& d : proposals[i]) rois[i].push_back(d.box);
    const net::RoiBatch roi_batch = net::roi_batch_of(rois);
    net::RoiHeadOutput refinement;
    if (roi_batch.rois.size(0) > 0)
      refinement = reference ? impl_->network->second_stage(out, roi_batch.rois, roi_batch.batch)
                             : impl_->plan->second_stage(out, roi_batch.rois, roi_batch.batch);
    roi_ms = net::ms_since(t);
    t = std::chrono::steady_clock::now();
    int64_t row = 0;
    for (size_t i = 0; i < clouds.size(); ++i) {
      if (proposals[i].empty()) continue;
      detections[i] = net::refine_detections(configs[i], proposals[i], refinement, row);
      row += static_cast<int64_t>(proposals[i].size());
    }
    post_ms += net::ms_since(t);
  }
  if (times != nullptr) *times = {voxelize_ms, stage[0], stage[1], stage[2], stage[3], roi_ms, post_ms};
  return detections;
}

}  // namespace voxeld
