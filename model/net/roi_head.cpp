#include "net/roi_head.h"

#include <cmath>

#include <ATen/record_function.h>

#include "common/error.h"
#include "detector/roi_point_features.h"
#include "net/train_kernels.h"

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
  int64_t in =
      points * o.mlp * static_cast<int64_t>(levels.size()) + (o.point_features ? points * kRoiPointFeatures : 0);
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
                                   const torch::Tensor& roi_batch, const torch::Tensor& point_features) {
  if (options.point_features != point_features.defined())
    throw invalid_input(std::string("RoI head: built ") + (options.point_features ? "with" : "without") +
                        " point features, given " + (point_features.defined() ? "some" : "none"));
  if (levels.size() != level_info.size())
    throw invalid_input("RoI head: " + std::to_string(levels.size()) + " levels given, built for " +
                        std::to_string(level_info.size()));
  const int64_t r = rois.size(0);
  std::vector<torch::Tensor> pooled;
  for (size_t l = 0; l < levels.size(); ++l) {
    const RoiPoolParams p = pool_params(l);
    RECORD_FUNCTION("voxeld::roi_pool_level", c10::ArrayRef<c10::IValue>{});
    const RoiPoolQuery q = roi_grid_query(levels[l], rois, roi_batch, p);
    auto mlp = mlps[l]->as<torch::nn::Sequential>();
    const auto& features = levels[l].features;  // (N, C_l)
    if (fused_training && torch::GradMode::is_enabled() && p.max_pool && train_kernels_support(features) &&
        roi_pool_train_supports(options.mlp, p.max_neighbours)) {
      // The first layer's voxel part once a voxel (W1_f f + b1), the rest in roi_pool_train's fused pass.
      const auto& first = mlp->at<torch::nn::LinearImpl>(0);
      const auto& second = mlp->at<torch::nn::LinearImpl>(2);
      const int64_t c = features.size(1);
      const auto voxel_part = torch::addmm(first.bias, features, first.weight.narrow(1, 3, c).t());  // (N, mlp)
      pooled.push_back(roi_pool_train(voxel_part, first.weight.narrow(1, 0, 3), second.weight, second.bias, q)
                           .reshape({r, -1, options.mlp}));  // (R, G^3, mlp)
      continue;
    }
    pooled.push_back(roi_pool(
        levels[l], q, p, [&](const torch::Tensor& x) { return mlp->forward(x); }, r));  // (R, G^3, mlp)
  }
  auto features = torch::cat(pooled, 2).reshape({r, -1});  // (R, G^3 * mlp * levels)
  if (point_features.defined()) features = torch::cat({features, point_features.to(features.options())}, 1);
  RECORD_FUNCTION("voxeld::roi_shared", c10::ArrayRef<c10::IValue>{});
  const auto h = shared->forward(features);
  return {confidence(h).squeeze(1), residual(h)};
}

RoiPoolParams RoiHeadImpl::pool_params(size_t l) const {
  RoiPoolParams p;
  p.grid = options.grid;
  p.query_range = level_info.at(l).query_range;
  p.max_neighbours = options.max_neighbours;
  p.max_pool = options.max_pool;
  p.voxel_size = level_info[l].voxel_size;
  p.origin = level_info[l].origin;
  return p;
}

torch::Tensor roi_point_feature_tensor(const torch::Tensor& points, const torch::Tensor& rois,
                                       const torch::Tensor& roi_batch, int grid) {
  const auto p = points.to(torch::kCPU, torch::kFloat32).contiguous();  // (P, 4)
  const auto b = rois.to(torch::kCPU, torch::kFloat64).contiguous();    // (R, 7)
  const auto f = roi_batch.to(torch::kCPU, torch::kInt64).contiguous();
  const int64_t r = b.size(0);
  std::vector<Box3D> boxes(static_cast<size_t>(r));
  const double* v = b.data_ptr<double>();
  for (int64_t i = 0; i < r; ++i)
    boxes[static_cast<size_t>(i)] = {v[i * 7],     v[i * 7 + 1], v[i * 7 + 2], v[i * 7 + 3],
                                     v[i * 7 + 4], v[i * 7 + 5], v[i * 7 + 6]};
  const std::vector<int64_t> frames(f.data_ptr<int64_t>(), f.data_ptr<int64_t>() + r);
  std::vector<float> features = roi_point_features(p.data_ptr<float>(), p.size(0), boxes, frames, grid);
  const int64_t width = static_cast<int64_t>(grid) * grid * grid * kRoiPointFeatures;
  return torch::from_blob(features.data(), {r, width}, torch::kFloat32).clone();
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

namespace {

// (F, 7) boxes -> (F, 8, 3) corners, differentiable.
torch::Tensor box_corners(const torch::Tensor& b) {
  static const float kSigns[8][3] = {{1, 1, 1},  {1, -1, 1},  {-1, -1, 1},  {-1, 1, 1},
                                     {1, 1, -1}, {1, -1, -1}, {-1, -1, -1}, {-1, 1, -1}};
  const auto signs =
      torch::from_blob(const_cast<float*>(&kSigns[0][0]), {1, 8, 3}, torch::kFloat32).to(b.device(), b.scalar_type());
  const auto local = signs * b.narrow(1, 3, 3).unsqueeze(1) * 0.5;  // (F, 8, 3)
  const auto c = torch::cos(b.select(1, 6)).unsqueeze(1), s = torch::sin(b.select(1, 6)).unsqueeze(1);
  const auto lx = local.select(2, 0), ly = local.select(2, 1);
  return torch::stack({b.select(1, 0).unsqueeze(1) + c * lx - s * ly, b.select(1, 1).unsqueeze(1) + s * lx + c * ly,
                       b.select(1, 2).unsqueeze(1) + local.select(2, 2)},
                      2);
}

// The residuals applied to their RoIs as decode_roi_residual does, differentiable in the residuals: (F, 7) each.
torch::Tensor decode_residuals(const torch::Tensor& rois, const torch::Tensor& r) {
  const auto c = torch::cos(rois.select(1, 6)), s = torch::sin(rois.select(1, 6));
  const auto diagonal = torch::sqrt(rois.select(1, 3).square() + rois.select(1, 4).square());
  const auto lx = r.select(1, 0) * diagonal, ly = r.select(1, 1) * diagonal;
  const auto sizes = rois.narrow(1, 3, 3) * torch::exp(r.narrow(1, 3, 3).clamp(-4, 4));
  return torch::cat(
      {(rois.select(1, 0) + c * lx - s * ly).unsqueeze(1), (rois.select(1, 1) + s * lx + c * ly).unsqueeze(1),
       (rois.select(1, 2) + r.select(1, 2) * rois.select(1, 5)).unsqueeze(1), sizes,
       (rois.select(1, 6) + r.select(1, 6)).unsqueeze(1)},
      1);
}

}  // namespace

RoiLosses roi_losses(const RoiHeadOutput& out, const std::vector<RoiTarget>& targets, double weight_confidence,
                     double weight_regression, double weight_corner, const RoiLossCounts* counts) {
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
  const double rois = std::max(1.0, counts ? counts->rois : static_cast<double>(r));
  const double foreground = std::max(1.0, counts ? counts->foreground : static_cast<double>(fg.size()));
  const auto conf_loss =
      torch::binary_cross_entropy_with_logits(out.confidence, conf_target, {}, {}, torch::Reduction::Sum) / rois;
  torch::Tensor reg_loss = torch::zeros({}, options);
  if (!fg.empty()) {
    const auto rows =
        torch::from_blob(fg.data(), {static_cast<int64_t>(fg.size())}, torch::kInt64).clone().to(out.residual.device());
    const auto target =
        torch::from_blob(residual.data(), {static_cast<int64_t>(fg.size()), 7}, torch::kFloat32).clone().to(options);
    const auto predicted = out.residual.index_select(0, rows);  // (F, 7)
    // Mean over the foreground RoIs' 7 residuals, times 7: summed residuals, averaged over foreground RoIs.
    reg_loss = weight_regression * torch::smooth_l1_loss(predicted, target, at::Reduction::Sum, 1.0 / 9.0) / foreground;
    if (weight_corner > 0) {
      // Voxel R-CNN's corner loss: the decoded box's 8 corners against the ground truth's, whichever way it faces
      // (the smaller distance to it or to it turned by pi), Huber with delta 1, averaged.
      std::vector<float> roi_values, gt_values;
      for (int64_t i : fg) {
        const RoiTarget& t = targets[static_cast<size_t>(i)];
        const Box3D gt = decode_roi_residual(t.roi, t.residual);
        for (double v : t.roi.as_array()) roi_values.push_back(static_cast<float>(v));
        for (double v : gt.as_array()) gt_values.push_back(static_cast<float>(v));
      }
      const auto f = static_cast<int64_t>(fg.size());
      const auto rois = torch::from_blob(roi_values.data(), {f, 7}, torch::kFloat32).clone().to(options);
      auto gt = torch::from_blob(gt_values.data(), {f, 7}, torch::kFloat32).clone().to(options);
      const auto corners = box_corners(decode_residuals(rois, predicted));  // (F, 8, 3)
      const auto gt_corners = box_corners(gt);
      gt.select(1, 6).add_(M_PI);
      const auto flipped = box_corners(gt);
      const auto distance = torch::min((corners - gt_corners).norm(2, 2), (corners - flipped).norm(2, 2));  // (F, 8)
      const auto huber = torch::where(distance < 1.0, 0.5 * distance.square(), distance - 0.5);
      reg_loss = reg_loss + weight_corner * huber.sum() / (8 * foreground);
    }
  }
  l.total = weight_confidence * conf_loss + reg_loss;
  l.confidence = conf_loss.item<double>();
  l.regression = reg_loss.item<double>();
  l.foreground = static_cast<int>(fg.size());
  return l;
}

}  // namespace voxeld::net
