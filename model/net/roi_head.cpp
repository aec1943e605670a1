#include "net/roi_head.h"

#include "common/error.h"

namespace voxeld::net {

RoiHeadImpl::RoiHeadImpl(const std::vector<RoiLevel>& levels, const RoiHeadOptions& o)
    : level_info(levels), options(o) {
  if (levels.empty()) throw invalid_input("RoI head: needs at least one backbone level");
  for (const RoiLevel& l : levels) {
    torch::nn::Sequential mlp(torch::nn::Linear(3 + l.channels, o.mlp), torch::nn::ReLU(),
                              torch::nn::Linear(o.mlp, o.mlp), torch::nn::ReLU());
    mlps->push_back(mlp);
  }
  register_module("mlps", mlps);
  const int64_t points = static_cast<int64_t>(o.grid) * o.grid * o.grid;
  int64_t in = points * o.mlp * static_cast<int64_t>(levels.size());
  shared = torch::nn::Sequential();
  for (int width : o.fc) {
    shared->push_back(torch::nn::Linear(torch::nn::LinearOptions(in, width).bias(false)));
    shared->push_back(torch::nn::BatchNorm1d(width));
    shared->push_back(torch::nn::ReLU());
    shared->push_back(torch::nn::Dropout(o.dropout));
    in = width;
  }
  register_module("shared", shared);
  confidence = register_module("confidence", torch::nn::Linear(in, 1));
  residual = register_module("residual", torch::nn::Linear(in, 7));
}

RoiHeadOutput RoiHeadImpl::forward(const std::vector<SparseVolume>& levels, const torch::Tensor& rois,
                                   const torch::Tensor& roi_batch) {
  if (levels.size() != level_info.size())
    throw invalid_input("RoI head: " + std::to_string(levels.size()) + " levels given, built for " +
                        std::to_string(level_info.size()));
  const int64_t r = rois.size(0);
  std::vector<torch::Tensor> pooled;
  for (size_t l = 0; l < levels.size(); ++l) {
    RoiPoolParams p;
    p.grid = options.grid;
    p.query_range = level_info[l].query_range;
    p.max_neighbours = options.max_neighbours;
    p.max_pool = options.max_pool;
    p.voxel_size = level_info[l].voxel_size;
    p.origin = level_info[l].origin;
    const RoiPoolQuery q = roi_grid_query(levels[l], rois, roi_batch, p);
    auto mlp = mlps[l]->as<torch::nn::Sequential>();
    pooled.push_back(roi_pool(
        levels[l], q, p, [&](const torch::Tensor& x) { return mlp->forward(x); }, r));  // (R, G^3, mlp)
  }
  const auto features = torch::cat(pooled, 2).reshape({r, -1});  // (R, G^3 * mlp * levels)
  const auto h = shared->forward(features);
  return {confidence(h).squeeze(1), residual(h)};
}

torch::Tensor roi_tensor(const std::vector<RoiTarget>& targets) {
  std::vector<float> v;
  for (const RoiTarget& t : targets) {
    const Box3D& b = t.roi;
    v.insert(v.end(),
             {static_cast<float>(b.x), static_cast<float>(b.y), static_cast<float>(b.z), static_cast<float>(b.dx),
              static_cast<float>(b.dy), static_cast<float>(b.dz), static_cast<float>(b.heading)});
  }
  return torch::from_blob(v.data(), {static_cast<int64_t>(targets.size()), 7}, torch::kFloat32).clone();
}

RoiLosses roi_losses(const RoiHeadOutput& out, const std::vector<RoiTarget>& targets, double weight_confidence,
                     double weight_regression) {
  const int64_t r = static_cast<int64_t>(targets.size());
  if (out.confidence.size(0) != r) throw invalid_input("RoI losses: one target a RoI");
  std::vector<float> confidence, residual;
  std::vector<int64_t> fg;
  for (int64_t i = 0; i < r; ++i) {
    const RoiTarget& t = targets[static_cast<size_t>(i)];
    confidence.push_back(static_cast<float>(t.confidence));
    if (t.regress) {
      fg.push_back(i);
      residual.insert(residual.end(), t.residual.begin(), t.residual.end());
    }
  }
  const auto options = out.confidence.options();
  const auto conf_target = torch::from_blob(confidence.data(), {r}, torch::kFloat32).clone().to(options);
  RoiLosses l;
  const auto conf_loss = torch::binary_cross_entropy_with_logits(out.confidence, conf_target);
  torch::Tensor reg_loss = torch::zeros({}, options);
  if (!fg.empty()) {
    const auto rows =
        torch::from_blob(fg.data(), {static_cast<int64_t>(fg.size())}, torch::kInt64).clone().to(out.residual.device());
    const auto target =
        torch::from_blob(residual.data(), {static_cast<int64_t>(fg.size()), 7}, torch::kFloat32).clone().to(options);
    reg_loss = torch::smooth_l1_loss(out.residual.index_select(0, rows), target, at::Reduction::Mean, 1.0 / 9.0) * 7;
  }
  l.total = weight_confidence * conf_loss + weight_regression * reg_loss;
  l.confidence = conf_loss.item<double>();
  l.regression = reg_loss.item<double>();
  l.foreground = static_cast<int>(fg.size());
  return l;
}

}  // namespace voxeld::net
