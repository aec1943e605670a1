#include "detector/targets.h"

#include <algorithm>
#include <cmath>

#include "geometry/iou.h"

namespace voxeld {

namespace {
constexpr double kDirectionOffset = M_PI / 4;

// The IoU that decides an anchor's label. Rotated BEV IoU makes a car turned 45 degrees from both anchors overlap
// a centred anchor of its own size by 0.41, below the background threshold; snapping each box to the nearer of
// 0 and 90 degrees first, as the field's assigners do, keeps one positive anchor at IoU near 1 whatever its heading.
Eigen::MatrixXd match_iou(const DetectorConfig& c, const std::vector<Box3D>& anchors, const std::vector<Box3D>& boxes) {
  if (c.anchor_match == AnchorMatch::Rotated) return bev_iou_matrix(anchors, boxes);
  auto snapped = [](const std::vector<Box3D>& in) {  // BEV boxes as axis-aligned rectangles
    std::vector<Box2D> out;
    out.reserve(in.size());
    for (const Box3D& b : in) {
      const bool across = std::abs(std::sin(b.heading)) > std::abs(std::cos(b.heading));  // nearer 90 degrees
      const double hx = (across ? b.dy : b.dx) / 2, hy = (across ? b.dx : b.dy) / 2;
      out.push_back({b.x - hx, b.y - hy, b.x + hx, b.y + hy});
    }
    return out;
  };
  return iou_2d_matrix(snapped(anchors), snapped(boxes));
}
}  // namespace

AnchorSet make_anchors(const DetectorConfig& c) {
  AnchorSet set;
  const auto map = c.feature_map();
  set.height = map[0];
  set.width = map[1];
  const int rotations = static_cast<int>(c.anchor_rotations.size());
  set.per_location = static_cast<int>(c.classes.size()) * rotations;
  const double step_x = c.voxel_size[0] * c.feature_stride(), step_y = c.voxel_size[1] * c.feature_stride();
  set.boxes.reserve(static_cast<size_t>(set.height) * set.width * set.per_location);
  for (int iy = 0; iy < set.height; ++iy) {
    for (int ix = 0; ix < set.width; ++ix) {
      const double x = c.point_range[0] + (ix + 0.5) * step_x, y = c.point_range[1] + (iy + 0.5) * step_y;
      for (size_t k = 0; k < c.classes.size(); ++k) {
        const AnchorClass& a = c.classes[k];
        for (double r : c.anchor_rotations) {
          set.boxes.push_back({x, y, a.z_centre, a.length, a.width, a.height, r});
          set.class_of.push_back(static_cast<int>(k));
        }
      }
    }
  }
  return set;
}

int direction_bin(double heading) {
  double v = std::fmod(heading - kDirectionOffset, 2 * M_PI);
  if (v < 0) v += 2 * M_PI;
  return v >= M_PI ? 1 : 0;
}

double resolve_heading(double heading, int bin) {
  const double v = heading - kDirectionOffset;
  const double in_period = v - std::floor(v / M_PI) * M_PI;  // [0, pi)
  return wrap_angle(in_period + kDirectionOffset + bin * M_PI);
}

std::array<float, 7> encode_box(const Box3D& g, const Box3D& a, bool direction_classifier) {
  const double diagonal = std::hypot(a.dx, a.dy);
  double dtheta = wrap_angle(g.heading - a.heading);
  if (direction_classifier) {
    dtheta = std::fmod(dtheta + M_PI / 2, M_PI);
    if (dtheta < 0) dtheta += M_PI;
    dtheta -= M_PI / 2;
  }
  return {static_cast<float>((g.x - a.x) / diagonal),
          static_cast<float>((g.y - a.y) / diagonal),
          static_cast<float>((g.z - a.z) / a.dz),
          static_cast<float>(std::log(g.dx / a.dx)),
          static_cast<float>(std::log(g.dy / a.dy)),
          static_cast<float>(std::log(g.dz / a.dz)),
          static_cast<float>(dtheta)};
}

Box3D decode_box(const std::array<float, 7>& d, const Box3D& a) {
  const double diagonal = std::hypot(a.dx, a.dy);
  // Clamp the log sizes so an untrained network cannot produce infinite boxes.
  auto size = [](double anchor, float log_ratio) {
    return anchor * std::exp(std::clamp<double>(log_ratio, -4.0, 4.0));
  };
  return {a.x + d[0] * diagonal, a.y + d[1] * diagonal, a.z + d[2] * a.dz,           size(a.dx, d[3]),
          size(a.dy, d[4]),      size(a.dz, d[5]),      wrap_angle(a.heading + d[6])};
}

AnchorTargets assign_targets(const DetectorConfig& c, const AnchorSet& anchors, const std::vector<GroundTruth>& gt) {
  const size_t n = anchors.boxes.size();
  AnchorTargets t;
  t.labels.assign(n, 0);
  t.regression.assign(n * 7, 0.0f);
  t.direction.assign(n, -1);
  std::vector<double> best_iou(n, 0.0), ignore_iou(n, 0.0);
  std::vector<int> best_gt(n, -1);
  for (size_t k = 0; k < c.classes.size(); ++k) {
    std::vector<size_t> anchor_index;
    std::vector<Box3D> class_anchors;
    for (size_t i = 0; i < n; ++i) {
      if (anchors.class_of[i] == static_cast<int>(k)) {
        anchor_index.push_back(i);
        class_anchors.push_back(anchors.boxes[i]);
      }
    }
    std::vector<Box3D> boxes;
    std::vector<int> gt_index;
    std::vector<Box3D> ignored;
    for (size_t g = 0; g < gt.size(); ++g) {
      if (gt[g].class_index == static_cast<int>(k)) {
        boxes.push_back(gt[g].box);
        gt_index.push_back(static_cast<int>(g));
      } else if (gt[g].class_index < 0) {
        ignored.push_back(gt[g].box);
      }
    }
    const double matched = c.classes[k].matched, unmatched = c.classes[k].unmatched;
    if (!boxes.empty()) {
      const Eigen::MatrixXd iou = match_iou(c, class_anchors, boxes);  // (A_k, G_k)
      for (Eigen::Index a = 0; a < iou.rows(); ++a) {
        Eigen::Index g;
        const double m = iou.row(a).maxCoeff(&g);
        const size_t i = anchor_index[static_cast<size_t>(a)];
        best_iou[i] = m;
        best_gt[i] = gt_index[static_cast<size_t>(g)];
        if (m >= matched)
          t.labels[i] = 1;
        else if (m >= unmatched)
          t.labels[i] = -1;
      }
      // The best anchor of each ground truth is positive even below the threshold.
      for (Eigen::Index g = 0; g < iou.cols(); ++g) {
        Eigen::Index a;
        if (iou.col(g).maxCoeff(&a) <= 0) continue;
        const size_t i = anchor_index[static_cast<size_t>(a)];
        t.labels[i] = 1;
        best_gt[i] = gt_index[static_cast<size_t>(g)];
      }
    }
    if (!ignored.empty()) {
      const Eigen::MatrixXd iou = match_iou(c, class_anchors, ignored);
      for (Eigen::Index a = 0; a < iou.rows(); ++a) {
        const size_t i = anchor_index[static_cast<size_t>(a)];
        if (t.labels[i] == 0 && iou.row(a).maxCoeff() >= unmatched) t.labels[i] = -1;
      }
    }
  }
  for (size_t i = 0; i < n; ++i) {
    if (t.labels[i] == 1) {
      const Box3D& g = gt[static_cast<size_t>(best_gt[i])].box;
      const auto delta = encode_box(g, anchors.boxes[i], c.direction_classifier);
      std::copy(delta.begin(), delta.end(), t.regression.begin() + static_cast<long>(i * 7));
      t.direction[i] = static_cast<int8_t>(direction_bin(g.heading));
      ++t.num_positive;
    } else if (t.labels[i] == 0) {
      ++t.num_negative;
    }
  }
  return t;
}

std::vector<ScoredBox> rotated_nms(std::vector<ScoredBox> boxes, double iou_threshold, int max_keep) {
  std::stable_sort(boxes.begin(), boxes.end(),
                   [](const ScoredBox& a, const ScoredBox& b) { return a.score > b.score; });
  std::vector<ScoredBox> kept;
  std::vector<double> kept_radius;  // half BEV diagonals: boxes whose circles are apart cannot overlap
  for (const ScoredBox& candidate : boxes) {
    if (static_cast<int>(kept.size()) >= max_keep) break;
    bool suppressed = false;
    const double radius = 0.5 * std::hypot(candidate.box.dx, candidate.box.dy);
    for (size_t j = 0; j < kept.size(); ++j) {
      const ScoredBox& k = kept[j];
      const double reach = radius + kept_radius[j];
      const double dx = k.box.x - candidate.box.x, dy = k.box.y - candidate.box.y;
      if (dx * dx + dy * dy >= reach * reach) continue;
      if (k.class_index == candidate.class_index && bev_iou(k.box, candidate.box) > iou_threshold) {
        suppressed = true;
        break;
      }
    }
    if (!suppressed) kept.push_back(candidate), kept_radius.push_back(radius);
  }
  return kept;
}

}  // namespace voxeld
