// The second stage (Voxel R-CNN): Voxel RoI pooling of each proposal from several sparse backbone levels, shared
// fully connected layers, an IoU-guided confidence and box residuals relative to the proposal (roi_targets.h),
// and their losses. Internal to model/net; built by VoxelNet when the config has roi_head = true.
#pragma once

#include <torch/torch.h>

#include <array>
#include <vector>

#include "detector/roi_targets.h"
#include "net/sparse_ops.h"

namespace voxeld::net {

struct RoiLevel {
  int channels = 0;
  std::array<double, 3> voxel_size{};  // (x, y, z) metres of one voxel at this level
  int query_range = 2;                 // Manhattan distance in this level's voxel index space
  std::array<double, 3> origin{};      // (x, y, z) where this level's voxel (0, 0, 0) has its corner
};

struct RoiHeadOptions {
  int grid = 6;
  int max_neighbours = 16;
  bool max_pool = true;
  int mlp = 32;  // the shared per-neighbour MLP's width at each level
  std::vector<int> fc = {256, 256};
  double dropout = 0.3;
  bool point_features = false;  // roi_point_features: G^3 x 4 more inputs to the shared layers
};

struct RoiHeadOutput {
  torch::Tensor confidence;  // (R,) logits of the IoU-guided confidence
  torch::Tensor residual;    // (R, 7) box residuals in each RoI's frame
};

struct RoiHeadImpl : torch::nn::Module {
  RoiHeadImpl(const std::vector<RoiLevel>& levels, const RoiHeadOptions& options);
  // levels: the backbone's sparse volumes, as many as given to the constructor; rois (R, 7) [x, y, z, dx, dy, dz,
  // heading]; roi_batch (R,) int64; point_features (R, G^3 x 4), roi_point_feature_tensor's, with point_features.
  RoiHeadOutput forward(const std::vector<SparseVolume>& levels, const torch::Tensor& rois,
                        const torch::Tensor& roi_batch, const torch::Tensor& point_features = {});
  RoiPoolParams pool_params(size_t level) const;  // the pooling settings of one level
  std::vector<RoiLevel> level_info;
  RoiHeadOptions options;
  torch::nn::ModuleList mlps;
  torch::nn::Sequential shared{nullptr};
  torch::nn::Linear confidence{nullptr}, residual{nullptr};
  bool fused_training = false;  // pooling through roi_pool_train while autograd records, where it applies
};
TORCH_MODULE(RoiHead);

struct RoiLosses {
  torch::Tensor total;                    // weighted confidence + regression
  double confidence = 0, regression = 0;  // regression: weighted SmoothL1 + corner
  int foreground = 0;
};
// BCE of the confidence against the IoU-guided targets over every sampled RoI; SmoothL1 of the residuals over the
// foreground ones (zero without foreground), plus with weight_corner > 0 the corner loss of their decoded boxes
// (counted in `regression`).
// The means divide by `counts` where given (the global batch's in data-parallel training), else by this batch's.
struct RoiLossCounts {
  double rois = 0, foreground = 0;
};
RoiLosses roi_losses(const RoiHeadOutput& out, const std::vector<RoiTarget>& targets, double weight_confidence = 1,
                     double weight_regression = 1, double weight_corner = 0, const RoiLossCounts* counts = nullptr);

// detector/roi_point_features.h's features of the RoIs as a (R, G^3 x 4) float32 CPU tensor: points (P, 4)
// [frame, x, y, z] (FirstStageOutput::points), rois (R, 7), roi_batch (R,) int64.
torch::Tensor roi_point_feature_tensor(const torch::Tensor& points, const torch::Tensor& rois,
                                       const torch::Tensor& roi_batch, int grid);

// RoIs as a (R, 7) float tensor.
torch::Tensor roi_tensor(const std::vector<RoiTarget>& targets);

}  // namespace voxeld::net
