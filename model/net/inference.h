// The trained network prepared for inference on the CPU (issue 13). Each BatchNorm is folded into the weights and
// bias of the layer before it. The VFE runs on a frame's real points only, not on the (V, T) padded table. The
// sparse convolutions are one GEMM with their bias. Voxel RoI pooling is one pass (sparse_ops.h: roi_pool_fused).
// The autograd modules stay what training and the reference path run. The plan reads their weights. It is built
// again when any parameter or buffer has changed since (their version counters), so validation during training
// sees the current weights. Internal to model/net.
#pragma once

#include <array>
#include <utility>
#include <vector>

#include "net/stages.h"

namespace voxeld::net {

class InferencePlan {
 public:
  // Float32 weights on the CPU; otherwise the reference modules run.
  static bool supports(VoxelNetImpl& network);
  explicit InferencePlan(VoxelNetImpl& network);
  // The network's weights are the ones this plan was built from.
  bool matches(VoxelNetImpl& network) const;

  // As VoxelNetImpl::forward and second_stage, under torch::NoGradGuard.
  FirstStageOutput forward(const VoxelBatch& batch, std::array<double, 4>* stage_ms = nullptr) const;
  RoiHeadOutput second_stage(const FirstStageOutput& first, const torch::Tensor& rois, const torch::Tensor& roi_batch,
                             size_t stage = 0) const;

  // A layer with its BatchNorm folded in: y = x W^T + b (a linear), or the convolution's weight and bias.
  struct Affine {
    torch::Tensor weight, bias;
  };

 private:
  VfeOutput vfe(const VoxelBatch& batch) const;
  torch::Tensor backbone_2d(const torch::Tensor& bev) const;

  VoxelNetImpl* network_;
  std::vector<std::pair<const void*, int64_t>> fingerprint_;  // data pointer and version of every weight
  // vfe: each layer's linear (C/2 outputs) and the final linear, folded (stacked or single VFE only).
  bool vfe_folded_ = false;
  std::vector<Affine> vfe_layers_;
  Affine vfe_final_;
  // backbone_3d (sparse): each block's (K * Cin, Cout) weight and bias, by level; conv_out last where present.
  std::vector<std::vector<Affine>> sparse_blocks_;
  // backbone_2d: each block's convolutions (stride of the first one) and its deconvolution.
  struct Conv {
    Affine affine;
    int64_t stride = 1;
  };
  std::vector<std::vector<Conv>> rpn_blocks_;
  std::vector<Conv> rpn_deblocks_;
  // roi_head (and each later stage of a cascade): each level's point MLP (voxel feature columns of layer 1
  // transposed, bias, relative-position columns, layer 2), the shared layers folded, and the two outputs.
  struct PointMlp {
    torch::Tensor feature_weight_t, bias1, rel_weight, weight2, bias2;
  };
  struct RoiStage {
    const RoiHeadImpl* head = nullptr;
    std::vector<PointMlp> mlps;
    std::vector<Affine> shared;
    Affine confidence, residual;
  };
  static RoiStage fold_roi_head(const RoiHeadImpl& head);
  std::vector<RoiStage> roi_stages_;
};

}  // namespace voxeld::net
