// The training losses: the first stage's on its anchor targets, and the second stage's on sampled RoIs.
#include <ATen/record_function.h>

#include "common/error.h"
#include "net/inference.h"
#include "net/stages.h"

namespace voxeld {

namespace net {

TargetBatch TargetBatch::to(const torch::Device& device, torch::ScalarType type) const {
  if (device.is_cpu() && type == regression.scalar_type()) return *this;
  return {labels.to(device), regression.to(device, type), direction.to(device)};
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

void Teacher::observe(const VoxelBatch& batch) {
  torch::NoGradGuard no_grad;
  if (plans.empty()) {
    for (VoxelNetImpl* model : models)
      plans.push_back(InferencePlan::supports(*model) ? std::make_shared<const InferencePlan>(*model) : nullptr);
  }
  first.clear();
  scores = torch::Tensor();
  for (size_t m = 0; m < models.size(); ++m) {
    first.push_back(plans[m] ? plans[m]->forward(batch) : models[m]->forward(batch));
    const auto p = torch::sigmoid(first.back().head.cls);  // (B, N)
    scores = scores.defined() ? scores + p : p;
  }
  scores = scores / static_cast<double>(models.size());
}

torch::Tensor Teacher::roi_confidence(const torch::Tensor& rois, const torch::Tensor& roi_batch) {
  torch::NoGradGuard no_grad;
  torch::Tensor mean;
  for (size_t m = 0; m < models.size(); ++m) {
    if (models[m]->roi_stage_count() == 0) return {};  // a one-stage teacher: the RoI targets keep their labels'
    const RoiHeadOutput out = plans[m] ? plans[m]->second_stage(first[m], rois, roi_batch, 0)
                                       : models[m]->second_stage(first[m], rois, roi_batch, 0);
    const auto p = torch::sigmoid(out.confidence);  // (R,)
    mean = mean.defined() ? mean + p : p;
  }
  return mean / static_cast<double>(models.size());
}

Losses compute_losses(const DetectorConfig& c, const HeadOutput& out, const TargetBatch& t, const CountSum& sum,
                      const Teacher* teacher) {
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
  // The targets: 1 and 0, or blended with the teacher's probabilities.
  auto target_pos = torch::ones_like(logits_pos), target_neg = torch::zeros_like(logits_neg);
  if (teacher != nullptr) {
    if (!teacher->scores.sizes().equals(out.cls.sizes()))
      throw invalid_input("distillation: the teacher's anchors are not the student's");
    const auto teacher_scores = teacher->scores.to(out.cls.scalar_type());
    target_pos = (1 - c.distill_alpha) + c.distill_alpha * teacher_scores.masked_select(pos);
    target_neg = c.distill_alpha * teacher_scores.masked_select(neg);
  }
  torch::Tensor pos_cls, neg_cls;
  if (c.loss == LossKind::Paper) {
    // Means over positives and over negatives, weighted 1.5 and 1.0 (the seed's loss).
    pos_cls = num_pos > 0
                  ? torch::binary_cross_entropy_with_logits(logits_pos, target_pos, {}, {}, torch::Reduction::Sum) /
                        pos_divisor
                  : out.cls.sum() * 0;
    neg_cls = num_neg > 0
                  ? torch::binary_cross_entropy_with_logits(logits_neg, target_neg, {}, {}, torch::Reduction::Sum) /
                        neg_divisor
                  : out.cls.sum() * 0;
  } else {
    // Sigmoid focal loss, summed and normalised by the number of positives (RetinaNet, SECOND); at soft targets
    // its weight |target - p|^gamma (quality focal loss), (1 - pt)^gamma at 0 and 1.
    // Without a teacher the weight is computed as 1 - pt, as before the teacher came: the same floats to the last
    // bit, so a run without one trains exactly as it did.
    auto focal = [&](const torch::Tensor& logits, const torch::Tensor& target, bool positive) {
      const auto p = torch::sigmoid(logits);
      const auto weight = teacher != nullptr ? (target - p).abs() : 1 - (positive ? p : 1 - p);
      const double alpha = positive ? c.focal_alpha : 1 - c.focal_alpha;
      const auto ce = torch::binary_cross_entropy_with_logits(logits, target, {}, {}, torch::Reduction::None);
      return (alpha * torch::pow(weight, c.focal_gamma) * ce).sum() / pos_divisor;
    };
    pos_cls = focal(logits_pos, target_pos, true);
    neg_cls = focal(logits_neg, target_neg, false);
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

std::vector<std::vector<RoiTarget>> net::sample_rois(const DetectorConfig& c, const AnchorSet& anchors,
                                                     const FirstStageOutput& first,
                                                     const std::vector<FrameBoxes>& gt_boxes,
                                                     std::vector<sim::Rng>& frame_rngs) {
  if (frame_rngs.size() != gt_boxes.size()) throw invalid_input("second stage losses: one random stream a frame");
  RoiSampling sampling;
  sampling.rois_per_frame = c.roi_per_frame;
  sampling.fg_fraction = c.roi_fg_fraction;
  sampling.reg_fg_iou = c.roi_fg_iou;
  sampling.cls_bg_iou = c.roi_confidence_iou[0];
  sampling.cls_fg_iou = c.roi_confidence_iou[1];
  sampling.hard_bg_iou = c.roi_hard_bg_iou;
  std::vector<std::vector<RoiTarget>> rois(gt_boxes.size());
  for (size_t f = 0; f < gt_boxes.size(); ++f) {
    RECORD_FUNCTION("voxeld::proposals_and_sampling", c10::ArrayRef<c10::IValue>{});
    std::vector<Box3D> proposals;
    for (const Detection& d : proposals_of(c, anchors, first.head, static_cast<int64_t>(f), c.proposals_train))
      proposals.push_back(d.box);
    // Each frame its own stream: the RoIs a frame samples do not depend on the frames batched with it.
    rois[f] = sample_roi_targets(proposals, gt_boxes[f].objects, sampling, frame_rngs[f], gt_boxes[f].ignored);
  }
  return rois;
}

std::vector<std::vector<RoiTarget>> net::next_stage_targets(const DetectorConfig& c, size_t stage,
                                                            const std::vector<std::vector<RoiTarget>>& rois,
                                                            const RoiHeadOutput& out,
                                                            const std::vector<FrameBoxes>& gt_boxes) {
  if (stage + 1 >= static_cast<size_t>(c.roi_stages) || stage >= c.roi_stage_fg_iou.size())
    throw invalid_input("next_stage_targets: stage " + std::to_string(stage + 1) + " is the cascade's last");
  RoiSampling sampling;
  sampling.reg_fg_iou = c.roi_stage_fg_iou[stage];
  sampling.cls_bg_iou = c.roi_confidence_iou[0];
  sampling.cls_fg_iou = c.roi_confidence_iou[1];
  sampling.hard_bg_iou = c.roi_hard_bg_iou;
  const auto residual = out.residual.detach().to(torch::kCPU, torch::kFloat32).contiguous();  // (R, 7)
  const float* r = residual.data_ptr<float>();
  std::vector<std::vector<RoiTarget>> next(rois.size());
  int64_t row = 0;
  for (size_t f = 0; f < rois.size(); ++f) {
    std::vector<Box3D> refined;
    for (const RoiTarget& t : rois[f]) {
      std::array<float, 7> delta;
      std::copy(r + row * 7, r + row * 7 + 7, delta.begin());
      refined.push_back(decode_roi_residual(t.roi, delta));
      ++row;
    }
    next[f] = roi_targets_of(refined, gt_boxes[f].objects, sampling, gt_boxes[f].ignored);
  }
  if (row != residual.size(0)) throw invalid_input("next_stage_targets: one residual row a RoI");
  return next;
}

namespace {

// Each RoI's confidence target blended with the teacher's confidence on it (in the RoIs' order).
void blend_confidence(std::vector<RoiTarget>& targets, const torch::Tensor& teacher_confidence, double alpha) {
  const auto p = teacher_confidence.to(torch::kCPU, torch::kFloat32).contiguous();  // (R,)
  if (p.size(0) != static_cast<int64_t>(targets.size()))
    throw invalid_input("distillation: one teacher confidence a RoI");
  const float* v = p.data_ptr<float>();
  for (size_t i = 0; i < targets.size(); ++i)
    targets[i].confidence = (1 - alpha) * targets[i].confidence + alpha * v[i];
}

}  // namespace

net::RoiLosses net::second_stage_losses(VoxelNetImpl& network, const FirstStageOutput& first,
                                        const std::vector<std::vector<RoiTarget>>& rois_per_frame,
                                        const std::vector<FrameBoxes>& gt_boxes, const CountSum& sum,
                                        Teacher* teacher) {
  const DetectorConfig& c = network.config;
  RoiLosses total;
  std::vector<std::vector<RoiTarget>> stage_rois = rois_per_frame;
  const size_t stages = network.roi_stage_count();
  for (size_t k = 0; k < stages; ++k) {
    std::vector<RoiTarget> targets;
    std::vector<std::vector<Box3D>> rois(stage_rois.size());
    for (size_t f = 0; f < stage_rois.size(); ++f) {
      for (const RoiTarget& t : stage_rois[f]) {
        rois[f].push_back(t.roi);
        targets.push_back(t);
      }
    }
    RoiLossCounts counts;
    counts.rois = static_cast<double>(targets.size());
    for (const RoiTarget& t : targets) counts.foreground += t.regress ? 1 : 0;
    if (sum) {  // on every rank, at every stage, RoIs or none
      const std::vector<double> all = sum({counts.rois, counts.foreground});
      counts.rois = all[0], counts.foreground = all[1];
    }
    if (targets.empty()) {
      stage_rois.assign(stage_rois.size(), {});  // nothing to refine: the later stages have no RoIs either
      continue;
    }
    const RoiBatch batch = roi_batch_of(rois);
    RECORD_FUNCTION("voxeld::roi_head", c10::ArrayRef<c10::IValue>{});
    const RoiHeadOutput out = network.second_stage(first, batch.rois, batch.batch, k);
    if (teacher != nullptr) {
      const torch::Tensor taught = teacher->roi_confidence(batch.rois, batch.batch);
      if (taught.defined()) blend_confidence(targets, taught, c.distill_alpha);
    }
    const RoiLosses l =
        roi_losses(out, targets, c.weight_roi_confidence, c.weight_roi_regression, c.weight_roi_corner, &counts);
    total.total = total.total.defined() ? total.total + l.total : l.total;
    total.confidence += l.confidence, total.regression += l.regression;
    if (k == 0) total.foreground = l.foreground;
    if (k + 1 < stages) stage_rois = next_stage_targets(c, k, stage_rois, out, gt_boxes);
  }
  if (!total.total.defined()) total.total = torch::zeros({});
  return total;
}

net::RoiLosses net::second_stage_losses(VoxelNetImpl& network, const AnchorSet& anchors, const FirstStageOutput& first,
                                        const std::vector<FrameBoxes>& gt_boxes, std::vector<sim::Rng>& frame_rngs,
                                        const CountSum& sum, Teacher* teacher) {
  return second_stage_losses(network, first, sample_rois(network.config, anchors, first, gt_boxes, frame_rngs),
                             gt_boxes, sum, teacher);
}

net::Losses net::detector_losses(VoxelNetImpl& network, const AnchorSet& anchors, const FirstStageOutput& out,
                                 const TargetBatch& targets, const std::vector<FrameBoxes>& gt_boxes,
                                 std::vector<sim::Rng>& frame_rngs, const CountSum& sum, Teacher* teacher) {
  Losses l = compute_losses(network.config, out.head, targets, sum, teacher);
  if (network.config.roi_head) {
    const RoiLosses roi = second_stage_losses(network, anchors, out, gt_boxes, frame_rngs, sum, teacher);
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

}  // namespace voxeld
