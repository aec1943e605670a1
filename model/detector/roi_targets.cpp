#include "detector/roi_targets.h"

#include <algorithm>
#include <cmath>

#include "common/error.h"
#include "geometry/iou.h"

namespace voxeld {

double iou_guided_confidence(double iou, double bg, double fg) {
  return std::clamp((iou - bg) / (fg - bg), 0.0, 1.0);
}

namespace {

// The heading difference in [-pi/2, pi/2]: a ground-truth box facing the other way is the same box turned by pi,
// so the refinement keeps the RoI's direction (the first stage's direction classifier decides it) and never learns
// a half turn.
double heading_residual(double d) {
  d = std::remainder(d, 2 * M_PI);  // [-pi, pi]
  if (d > M_PI / 2) d -= M_PI;
  if (d < -M_PI / 2) d += M_PI;
  return d;
}

}  // namespace

std::array<float, 7> encode_roi_residual(const Box3D& roi, const Box3D& gt) {
  const double c = std::cos(roi.heading), s = std::sin(roi.heading);
  const double dx = gt.x - roi.x, dy = gt.y - roi.y;
  const double diagonal = std::hypot(roi.dx, roi.dy);
  return {static_cast<float>((c * dx + s * dy) / diagonal),
          static_cast<float>((-s * dx + c * dy) / diagonal),
          static_cast<float>((gt.z - roi.z) / roi.dz),
          static_cast<float>(std::log(gt.dx / roi.dx)),
          static_cast<float>(std::log(gt.dy / roi.dy)),
          static_cast<float>(std::log(gt.dz / roi.dz)),
          static_cast<float>(heading_residual(gt.heading - roi.heading))};
}

Box3D decode_roi_residual(const Box3D& roi, const std::array<float, 7>& r) {
  const double c = std::cos(roi.heading), s = std::sin(roi.heading);
  const double diagonal = std::hypot(roi.dx, roi.dy);
  const double lx = r[0] * diagonal, ly = r[1] * diagonal;
  Box3D b;
  b.x = roi.x + c * lx - s * ly;
  b.y = roi.y + s * lx + c * ly;
  b.z = roi.z + r[2] * roi.dz;
  // Log sizes clamped, so an untrained head cannot give infinite boxes.
  b.dx = roi.dx * std::exp(std::clamp<double>(r[3], -4.0, 4.0));
  b.dy = roi.dy * std::exp(std::clamp<double>(r[4], -4.0, 4.0));
  b.dz = roi.dz * std::exp(std::clamp<double>(r[5], -4.0, 4.0));
  b.heading = roi.heading + r[6];
  return b;
}

namespace {

// A RoI's target: its best ground-truth box (row `row` of iou, RoIs x ground truth), the confidence ramp, and the
// residual where it is foreground.
RoiTarget target_of(const Box3D& roi, const std::vector<Box3D>& gt, const Eigen::MatrixXd& iou, Eigen::Index row,
                    const RoiSampling& p) {
  RoiTarget t;
  t.roi = roi;
  if (!gt.empty()) {
    Eigen::Index best = 0;
    t.iou = iou.row(row).maxCoeff(&best);
    t.gt = static_cast<int>(best);
  }
  t.confidence = iou_guided_confidence(t.iou, p.cls_bg_iou, p.cls_fg_iou);
  t.regress = t.iou >= p.reg_fg_iou;
  if (t.regress) t.residual = encode_roi_residual(t.roi, gt[static_cast<size_t>(t.gt)]);
  return t;
}

}  // namespace

std::vector<RoiTarget> sample_roi_targets(const std::vector<Box3D>& proposals, const std::vector<Box3D>& gt,
                                          const RoiSampling& p, sim::Rng& rng, const std::vector<Box3D>& ignored) {
  if (!(p.fg_fraction >= 0 && p.fg_fraction <= 1 && p.cls_bg_iou < p.cls_fg_iou && p.rois_per_frame > 0))
    throw invalid_input("RoI sampling: bad settings (fg_fraction in [0, 1], cls_bg_iou < cls_fg_iou, rois > 0)");
  std::vector<Box3D> candidates = proposals;
  candidates.insert(candidates.end(), gt.begin(), gt.end());
  const Eigen::MatrixXd iou = gt.empty() ? Eigen::MatrixXd() : iou_3d_matrix(candidates, gt);
  const Eigen::MatrixXd ignored_iou = ignored.empty() ? Eigen::MatrixXd() : iou_3d_matrix(candidates, ignored);
  std::vector<RoiTarget> all(candidates.size());
  std::vector<size_t> fg, hard_bg, easy_bg;
  for (size_t i = 0; i < candidates.size(); ++i) {
    const RoiTarget& t = all[i] = target_of(candidates[i], gt, iou, static_cast<Eigen::Index>(i), p);
    if (t.regress) {
      fg.push_back(i);
    } else if (ignored.empty() || ignored_iou.row(static_cast<Eigen::Index>(i)).maxCoeff() < p.hard_bg_iou) {
      (t.iou >= p.hard_bg_iou ? hard_bg : easy_bg).push_back(i);
    }
  }
  // Draw k of a list without replacement (partial Fisher-Yates), or all of it when it is short.
  auto draw = [&](std::vector<size_t>& from, size_t k) {
    k = std::min(k, from.size());
    for (size_t i = 0; i < k; ++i) std::swap(from[i], from[i + static_cast<size_t>(rng.uniform() * (from.size() - i))]);
    from.resize(k);
    return from;
  };
  const size_t n = static_cast<size_t>(p.rois_per_frame);
  const size_t fg_wanted = static_cast<size_t>(std::round(p.fg_fraction * n));
  std::vector<size_t> chosen = draw(fg, fg_wanted);
  const size_t bg_wanted = n - chosen.size();
  size_t hard_wanted = static_cast<size_t>(std::round(p.hard_bg_fraction * bg_wanted));
  size_t easy_wanted = bg_wanted - hard_wanted;
  // When one band is short, the other fills in.
  if (hard_bg.size() < hard_wanted) easy_wanted += hard_wanted - hard_bg.size();
  if (easy_bg.size() < easy_wanted) hard_wanted += easy_wanted - easy_bg.size();
  for (size_t i : draw(hard_bg, hard_wanted)) chosen.push_back(i);
  for (size_t i : draw(easy_bg, easy_wanted)) chosen.push_back(i);
  std::vector<RoiTarget> out;
  for (size_t i : chosen) out.push_back(all[i]);
  return out;
}

std::vector<RoiTarget> roi_targets_of(const std::vector<Box3D>& rois, const std::vector<Box3D>& gt,
                                      const RoiSampling& p, const std::vector<Box3D>& ignored) {
  const Eigen::MatrixXd iou = gt.empty() || rois.empty() ? Eigen::MatrixXd() : iou_3d_matrix(rois, gt);
  const Eigen::MatrixXd ignored_iou =
      ignored.empty() || rois.empty() ? Eigen::MatrixXd() : iou_3d_matrix(rois, ignored);
  std::vector<RoiTarget> out;
  for (size_t i = 0; i < rois.size(); ++i) {
    const RoiTarget t = target_of(rois[i], gt, iou, static_cast<Eigen::Index>(i), p);
    if (!t.regress && !ignored.empty() && ignored_iou.row(static_cast<Eigen::Index>(i)).maxCoeff() >= p.hard_bg_iou)
      continue;  // on an uncertain object: neither a target nor background
    out.push_back(t);
  }
  return out;
}

}  // namespace voxeld
