// vfe: the voxel batch (the padded point tables) and the voxel feature encoder.
#include <cstring>

#include "net/stages.h"
#include "net/train_kernels.h"

namespace voxeld {

namespace net {

namespace {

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

VoxelBatch VoxelBatch::to(const torch::Device& device, torch::ScalarType type) const {
  if (device.is_cpu() && type == features.scalar_type()) return *this;
  VoxelBatch b = *this;
  b.features = features.to(device, type), b.mask = mask.to(device, type);
  if (bev.defined()) b.bev = bev.to(device, type);
  return b;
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

namespace {

// BatchNorm1d over h (P, C) as over a (rows, C) table holding h and rows - P rows of zeros: the padded VFE table's
// statistics, running statistics updated as BatchNorm1d would; a frozen (eval-mode) norm uses its running ones.
torch::Tensor padded_batch_norm(torch::nn::BatchNorm1dImpl& bn, const torch::Tensor& h, int64_t rows) {
  const auto& o = bn.options;
  if (!bn.is_training()) return (h - bn.running_mean) * torch::rsqrt(bn.running_var + o.eps()) * bn.weight + bn.bias;
  const double n = static_cast<double>(rows), zeros = static_cast<double>(rows - h.size(0));
  const auto mean = h.sum(0) / n;  // (C)
  const auto centred = h - mean;
  const auto var = (centred.square().sum(0) + zeros * mean.square()) / n;  // biased, as the normalisation uses
  {
    torch::NoGradGuard no_grad;
    const double m = o.momentum().value_or(kBatchNormMomentum);
    bn.running_mean.mul_(1 - m).add_(mean.detach() * m);
    bn.running_var.mul_(1 - m).add_(var.detach() * (m * n / std::max(1.0, n - 1)));
    bn.num_batches_tracked.add_(1);
  }
  return centred * torch::rsqrt(var + o.eps()) * bn.weight + bn.bias;
}

}  // namespace

VfeOutput VoxelFeatureEncoderImpl::forward_points(const VoxelBatch& batch) {
  const int64_t v = batch.features.size(0), t = batch.features.size(1);
  const auto rows = batch.mask.reshape({v * t}).nonzero().squeeze(1);  // (P,) the real points in the (V T) table
  const auto voxel_of = torch::div(rows, t, "floor");                  // (P,)
  torch::Tensor x = batch.features.reshape({v * t, batch.features.size(2)}).index_select(0, rows);  // (P, 7)
  for (const auto& module : *layers) {
    auto* layer = module->as<VfeLayer>();
    const auto h = torch::relu(padded_batch_norm(*layer->norm, layer->linear(x), v * t));  // (P, C/2)
    x = torch::cat({h, voxel_max_train(h, voxel_of, v).index_select(0, voxel_of)}, 1);     // (P, C)
  }
  const auto h = torch::relu(padded_batch_norm(*final_norm, final_linear(x), v * t));  // (P, C_out)
  return {voxel_max_train(h, voxel_of, v)};                                            // (V, C_out)
}

VfeOutput VoxelFeatureEncoderImpl::forward(const VoxelBatch& batch) {
  // A voxel holds at least one point: a batch with voxels has points for the points path.
  if (!mean && fused_training && torch::GradMode::is_enabled() && train_kernels_support(batch.features) &&
      batch.features.size(0) > 0)
    return forward_points(batch);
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

}  // namespace net

}  // namespace voxeld
