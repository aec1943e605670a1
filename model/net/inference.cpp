#include "net/inference.h"

#include <algorithm>

#include "common/error.h"

namespace voxeld::net {

namespace {

std::vector<std::pair<const void*, int64_t>> fingerprint_of(VoxelNetImpl& network) {
  std::vector<std::pair<const void*, int64_t>> f;
  for (const auto& p : network.parameters(true)) f.emplace_back(p.data_ptr(), p._version());
  for (const auto& b : network.buffers(true)) f.emplace_back(b.data_ptr(), b._version());
  return f;
}

// A BatchNorm in eval mode as y = x * scale + shift, per channel.
template <class Norm>
std::pair<torch::Tensor, torch::Tensor> scale_shift(const Norm& norm) {
  const auto scale = norm->weight / torch::sqrt(norm->running_var + norm->options.eps());
  return {scale, norm->bias - norm->running_mean * scale};
}

// A bias-free linear (out, in) followed by a BatchNorm: y = x W'^T + b' with W' = diag(scale) W.
template <class Norm>
InferencePlan::Affine fold_linear(const torch::Tensor& weight, const Norm& norm) {
  const auto [scale, shift] = scale_shift(norm);
  return {(weight * scale.unsqueeze(1)).contiguous(), shift.contiguous()};
}

// A bias-free Conv2d weight (out, in, kh, kw), or ConvTranspose2d (in, out, kh, kw) with out_axis 1, and its
// BatchNorm2d.
template <class Norm>
InferencePlan::Affine fold_conv(const torch::Tensor& weight, const Norm& norm, int64_t out_axis) {
  const auto [scale, shift] = scale_shift(norm);
  std::vector<int64_t> shape(4, 1);
  shape[static_cast<size_t>(out_axis)] = scale.size(0);
  return {(weight * scale.reshape(shape)).contiguous(), shift.contiguous()};
}

// Max over each voxel's points of h (P, C), points grouped by voxel (first[i] .. first[i + 1]); h >= 0 (after
// ReLU), as the padded path's masked max over zeros and points. -> (V, C)
torch::Tensor segment_max(const torch::Tensor& h, const std::vector<int64_t>& first) {
  const int64_t v = static_cast<int64_t>(first.size()) - 1, c = h.size(1);
  auto out = torch::zeros({v, c}, h.options());
  const float* in = h.data_ptr<float>();
  float* o = out.data_ptr<float>();
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < v; ++i) {
    float* row = o + i * c;
    for (int64_t p = first[static_cast<size_t>(i)]; p < first[static_cast<size_t>(i) + 1]; ++p) {
      const float* x = in + p * c;
      for (int64_t k = 0; k < c; ++k) row[k] = std::max(row[k], x[k]);
    }
  }
  return out;
}

// relu(ConvTranspose2d(x) + bias) for a kernel equal to its stride s, written into channels offset.. of out
// (B, C_total, H s, W s). Each input pixel then feeds its own s x s output pixels: one GEMM (Cout s s, Cin) x
// (Cin, H W), then a pass that interleaves its rows into the output with bias and ReLU. It saves LibTorch's
// transposed convolution, the separate ReLU and the concatenation's copy.
void upsample_relu_into(const torch::Tensor& x, const InferencePlan::Affine& up, int64_t s, torch::Tensor& out,
                        int64_t offset) {
  const int64_t batch = x.size(0), cin = x.size(1), h = x.size(2), w = x.size(3), cout = up.bias.size(0);
  const int64_t rows = h * s, cols = w * s, total = out.size(1);
  const float* bias = up.bias.data_ptr<float>();
  for (int64_t b = 0; b < batch; ++b) {
    const auto y = torch::mm(up.weight, x[b].reshape({cin, h * w}));  // (Cout s s, H W)
    const float* in = y.data_ptr<float>();
    float* o = out.data_ptr<float>() + (b * total + offset) * rows * cols;
#pragma omp parallel for collapse(2) schedule(static)
    for (int64_t c = 0; c < cout; ++c)
      for (int64_t r = 0; r < rows; ++r) {
        float* row = o + (c * rows + r) * cols;
        const int64_t dy = r % s;
        for (int64_t dx = 0; dx < s; ++dx) {
          const float* src = in + ((c * s + dy) * s + dx) * h * w + (r / s) * w;
          for (int64_t i = 0; i < w; ++i) row[i * s + dx] = std::max(src[i] + bias[c], 0.0F);
        }
      }
  }
}

}  // namespace

bool InferencePlan::supports(VoxelNetImpl& network) {
  for (const auto& p : network.parameters(true))
    if (!p.device().is_cpu() || p.scalar_type() != torch::kFloat32) return false;
  return true;
}

InferencePlan::InferencePlan(VoxelNetImpl& network) : network_(&network), fingerprint_(fingerprint_of(network)) {
  torch::NoGradGuard no_grad;
  if (network.vfe && !network.vfe->mean) {
    vfe_folded_ = true;
    for (const auto& layer : *network.vfe->layers) {
      const auto* l = layer->as<VfeLayer>();
      vfe_layers_.push_back(fold_linear(l->linear->weight, l->norm));
    }
    vfe_final_ = fold_linear(network.vfe->final_linear->weight, network.vfe->final_norm);
  }
  if (network.backbone_3d_sparse) {
    auto fold_block = [](const SparseConvBlockImpl& b) {
      // (K, Cin, Cout) -> (K * Cin, Cout), each output column scaled.
      const auto [scale, shift] = scale_shift(b.norm);
      return Affine{(b.weight.reshape({-1, b.weight.size(2)}) * scale.unsqueeze(0)).contiguous(), shift.contiguous()};
    };
    for (const auto& level : network.backbone_3d_sparse->levels) {
      std::vector<Affine> blocks;
      for (const auto& block : *level) blocks.push_back(fold_block(*block->as<SparseConvBlock>()));
      sparse_blocks_.push_back(std::move(blocks));
    }
    if (network.backbone_3d_sparse->conv_out)
      sparse_blocks_.push_back({fold_block(*network.backbone_3d_sparse->conv_out)});
  }
  for (size_t b = 0; b < network.backbone_2d->blocks->size(); ++b) {
    const auto& block = *network.backbone_2d->blocks[b]->as<torch::nn::Sequential>();
    std::vector<Conv> convs;
    for (size_t i = 0; i + 1 < block.size(); i += 3) {
      const auto* conv = block[i]->as<torch::nn::Conv2d>();
      const auto* norm = block[i + 1]->as<torch::nn::BatchNorm2d>();
      convs.push_back({fold_conv(conv->weight, norm, 0), (*conv->options.stride())[0]});
    }
    rpn_blocks_.push_back(std::move(convs));
    const auto& deblock = *network.backbone_2d->deblocks[b]->as<torch::nn::Sequential>();
    const auto* deconv = deblock[0]->as<torch::nn::ConvTranspose2d>();
    const auto* norm = deblock[1]->as<torch::nn::BatchNorm2d>();
    // backbone_2d builds each deconvolution with its kernel equal to its stride (square), which upsample_relu_into
    // relies on. (Cin, Cout, s, s) -> (Cout * s * s, Cin): one GEMM row an output channel and offset.
    const int64_t up = (*deconv->options.stride())[0];
    Affine folded = fold_conv(deconv->weight, norm, 1);
    folded.weight = folded.weight.permute({1, 2, 3, 0}).reshape({-1, folded.weight.size(0)}).contiguous();
    rpn_deblocks_.push_back({folded, up});
  }
  for (size_t k = 0; k < network.roi_stage_count(); ++k) roi_stages_.push_back(fold_roi_head(network.roi_stage(k)));
}

InferencePlan::RoiStage InferencePlan::fold_roi_head(const RoiHeadImpl& head) {
  RoiStage stage;
  stage.head = &head;
  for (const auto& mlp : *head.mlps) {
    const auto& seq = *mlp->as<torch::nn::Sequential>();
    const auto* l1 = seq[0]->as<torch::nn::Linear>();
    const auto* l2 = seq[2]->as<torch::nn::Linear>();
    const int64_t in = l1->weight.size(1);
    stage.mlps.push_back({l1->weight.narrow(1, 3, in - 3).t().contiguous(), l1->bias.contiguous(),
                          l1->weight.narrow(1, 0, 3).contiguous(), l2->weight.contiguous(), l2->bias.contiguous()});
  }
  const auto& shared = *head.shared;
  for (size_t i = 0; i + 1 < shared.size(); i += 4) {
    const auto* linear = shared[i]->as<torch::nn::Linear>();
    stage.shared.push_back(fold_linear(linear->weight, shared[i + 1]->as<torch::nn::BatchNorm1d>()));
  }
  stage.confidence = {head.confidence->weight.contiguous(), head.confidence->bias.contiguous()};
  stage.residual = {head.residual->weight.contiguous(), head.residual->bias.contiguous()};
  return stage;
}

bool InferencePlan::matches(VoxelNetImpl& network) const {
  return &network == network_ && fingerprint_of(network) == fingerprint_;
}

VfeOutput InferencePlan::vfe(const VoxelBatch& batch) const {
  if (!vfe_folded_) return network_->vfe->forward(batch);
  // The real points of each voxel, packed: they fill each voxel's first slots (make_voxel_batch).
  const int64_t v = batch.features.size(0), t = batch.features.size(1);
  const auto mask = batch.mask.contiguous();
  const float* m = mask.data_ptr<float>();
  std::vector<int64_t> first(static_cast<size_t>(v) + 1, 0), rows, voxel_of;
  rows.reserve(static_cast<size_t>(v) * 4);
  for (int64_t i = 0; i < v; ++i) {
    for (int64_t p = 0; p < t && m[i * t + p] > 0; ++p) rows.push_back(i * t + p), voxel_of.push_back(i);
    first[static_cast<size_t>(i) + 1] = static_cast<int64_t>(rows.size());
  }
  const auto n = static_cast<int64_t>(rows.size());
  const auto row_index = torch::from_blob(rows.data(), {n}, torch::kInt64);
  const auto voxel_index = torch::from_blob(voxel_of.data(), {n}, torch::kInt64);
  torch::Tensor x = batch.features.reshape({v * t, batch.features.size(2)}).index_select(0, row_index);  // (P, 7)
  for (const Affine& layer : vfe_layers_) {
    const auto h = torch::addmm(layer.bias, x, layer.weight.t()).relu_();        // (P, C/2)
    x = torch::cat({h, segment_max(h, first).index_select(0, voxel_index)}, 1);  // (P, C)
  }
  const auto h = torch::addmm(vfe_final_.bias, x, vfe_final_.weight.t()).relu_();  // (P, C_out)
  return {segment_max(h, first)};                                                  // (V, C_out)
}

torch::Tensor InferencePlan::backbone_2d(const torch::Tensor& bev) const {
  int64_t channels = 0;
  for (const Conv& up : rpn_deblocks_) channels += up.affine.bias.size(0);
  torch::Tensor out;  // (B, sum of rpn_upsample_filters, H', W')
  torch::Tensor x = bev;
  int64_t offset = 0;
  for (size_t b = 0; b < rpn_blocks_.size(); ++b) {
    for (const Conv& conv : rpn_blocks_[b])
      x = torch::conv2d(x, conv.affine.weight, conv.affine.bias, conv.stride, 1).relu_();
    x = x.contiguous();
    const Conv& up = rpn_deblocks_[b];
    if (!out.defined()) out = torch::empty({x.size(0), channels, x.size(2) * up.stride, x.size(3) * up.stride});
    upsample_relu_into(x, up.affine, up.stride, out, offset);
    offset += up.affine.bias.size(0);
  }
  return out;
}

FirstStageOutput InferencePlan::forward(const VoxelBatch& batch, std::array<double, 4>* ms) const {
  torch::NoGradGuard no_grad;
  VoxelNetImpl& n = *network_;
  return n.forward_with(batch, ms,
                        {[&](const VoxelBatch& b) { return vfe(b); },
                         [&](const VfeOutput& features, const VoxelBatch& b) {
                           if (!n.backbone_3d_sparse) return n.backbone_3d->forward(features, b);
                           return n.backbone_3d_sparse->forward_with(
                               features, b,
                               [&](size_t level, size_t index, const torch::Tensor& f, const Rulebook& rulebook) {
                                 const Affine& block = sparse_blocks_[level][index];
                                 return sparse_conv_relu_fused(f, block.weight, block.bias, rulebook);  // (M, Cout)
                               });
                         },
                         [&](const BevMap& bev) { return Backbone2dOutput{backbone_2d(bev.map)}; },
                         [&](const Backbone2dOutput& f) { return n.dense_head->classify(f); }});
}

RoiHeadOutput InferencePlan::second_stage(const FirstStageOutput& first, const torch::Tensor& rois,
                                          const torch::Tensor& roi_batch, size_t stage_index) const {
  torch::NoGradGuard no_grad;
  if (stage_index >= roi_stages_.size())
    throw invalid_input("second stage: RoI stage " + std::to_string(stage_index + 1) + " of " +
                        std::to_string(roi_stages_.size()));
  const RoiStage& stage = roi_stages_[stage_index];
  const RoiHeadImpl& head = *stage.head;
  if (first.levels.size() != stage.mlps.size())
    throw invalid_input("RoI head: " + std::to_string(first.levels.size()) + " levels given, built for " +
                        std::to_string(stage.mlps.size()));
  const int64_t r = rois.size(0),
                per_roi = static_cast<int64_t>(head.options.grid) * head.options.grid * head.options.grid;
  const int64_t width = head.options.mlp;
  auto pooled = torch::empty({r, per_roi, width * static_cast<int64_t>(stage.mlps.size())});  // (R, G^3, L * mlp)
  for (size_t l = 0; l < stage.mlps.size(); ++l) {
    const PointMlp& mlp = stage.mlps[l];
    const SparseVolume& level = first.levels[l];
    RoiPointMlp point_mlp{torch::addmm(mlp.bias1, level.features, mlp.feature_weight_t), mlp.rel_weight, mlp.weight2,
                          mlp.bias2};
    roi_pool_fused(level, rois, roi_batch, head.pool_params(l), point_mlp, pooled, static_cast<int64_t>(l) * width);
  }
  torch::Tensor h = pooled.reshape({r, -1});  // (R, G^3 * L * mlp), as RoiHeadImpl::forward concatenates
  if (head.options.point_features)
    h = torch::cat({h, roi_point_feature_tensor(first.points, rois, roi_batch, head.options.grid)}, 1);
  for (const Affine& layer : stage.shared) h = torch::addmm(layer.bias, h, layer.weight.t()).relu_();
  return {torch::addmm(stage.confidence.bias, h, stage.confidence.weight.t()).squeeze(1),
          torch::addmm(stage.residual.bias, h, stage.residual.weight.t())};
}

}  // namespace voxeld::net
