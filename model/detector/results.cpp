#include "detector/results.h"

#include <algorithm>
#include <cmath>

#include "common/error.h"

namespace voxeld {

std::vector<KittiObject> detections_to_kitti(const std::vector<Detection>& detections, const Calibration& calib,
                                             ImageSize image) {
  std::vector<KittiObject> out;
  for (const Detection& d : detections) {
    KittiObject o;
    o.type = d.label;
    o.truncated = -1;
    o.occluded = -1;
    o.box = lidar_to_camera_box(d.box, calib);
    if (o.box.z <= 0.1) continue;
    const auto box2d = project_to_image_box(camera_box_corners(o.box), calib, image);
    if (!box2d) continue;
    o.bbox = *box2d;
    o.alpha = observation_alpha(o.box);
    o.score = d.score;
    out.push_back(o);
  }
  return out;
}

std::vector<KittiObject> pseudo_labels(const std::vector<Detection>& detections, const Calibration& calib,
                                       ImageSize image, double positive, double ignore) {
  if (!(ignore >= 0 && ignore <= positive && positive <= 1)) {
    throw invalid_input("pseudo labels: need 0 <= ignore <= positive <= 1, got ignore " + std::to_string(ignore) +
                        ", positive " + std::to_string(positive));
  }
  std::vector<Detection> kept;
  for (const Detection& d : detections)
    if (d.score >= ignore) kept.push_back(d);
  std::vector<KittiObject> labels = detections_to_kitti(kept, calib, image);
  for (KittiObject& l : labels) {
    if (l.score.value_or(0) >= positive) {
      l.occluded = 0;  // unknown for a pseudo-label; 0 keeps it in every difficulty's training set
      l.truncated = 0;
    } else {
      l.type = "DontCare";
      l.occluded = -1;
      l.truncated = -1;
    }
    l.score.reset();
  }
  return labels;
}

std::vector<std::vector<KittiObject>> temporal_pseudo_labels(const std::vector<std::vector<Detection>>& per_scan,
                                                             const std::vector<Eigen::Isometry3d>& poses,
                                                             const Calibration& calib, ImageSize image, double positive,
                                                             double ignore, const TemporalCheck& check,
                                                             int* flickering) {
  if (per_scan.size() != poses.size()) {
    throw invalid_input("temporal pseudo labels: " + std::to_string(per_scan.size()) + " scans of detections but " +
                        std::to_string(poses.size()) + " poses");
  }
  if (check.window < 1 || !(check.match_distance > 0))
    throw invalid_input("temporal pseudo labels: need a window >= 1 scan and a match distance > 0");
  const int n = static_cast<int>(per_scan.size());
  int flickered = 0;
  std::vector<std::vector<KittiObject>> out;
  for (int i = 0; i < n; ++i) {
    // Each neighbour's boxes that may confirm one (scoring >= ignore), their centres moved into scan i's frame once.
    struct Seen {
      int class_index;
      Eigen::Vector3d centre;
    };
    std::vector<std::vector<Seen>> neighbours;
    for (int j = std::max(0, i - check.window); j <= std::min(n - 1, i + check.window); ++j) {
      if (j == i) continue;
      const Eigen::Isometry3d to_i = poses[static_cast<size_t>(i)].inverse() * poses[static_cast<size_t>(j)];
      std::vector<Seen>& seen = neighbours.emplace_back();
      for (const Detection& e : per_scan[static_cast<size_t>(j)])
        if (e.score >= ignore) seen.push_back({e.class_index, to_i * Eigen::Vector3d(e.box.x, e.box.y, e.box.z)});
    }
    std::vector<Detection> kept;
    for (const Detection& d : per_scan[static_cast<size_t>(i)]) {
      if (d.score < positive) {
        kept.push_back(d);
        continue;
      }
      const bool agreed = std::all_of(neighbours.begin(), neighbours.end(), [&](const std::vector<Seen>& seen) {
        return std::any_of(seen.begin(), seen.end(), [&](const Seen& e) {
          return e.class_index == d.class_index &&
                 std::hypot(e.centre.x() - d.box.x, e.centre.y() - d.box.y) <= check.match_distance;
        });
      });
      if (agreed) {
        kept.push_back(d);
        continue;
      }
      ++flickered;
      if (ignore < positive) {
        Detection uncertain = d;
        uncertain.score = static_cast<float>((ignore + positive) / 2);  // in [ignore, positive): an ignored region
        kept.push_back(uncertain);
      }
    }
    out.push_back(pseudo_labels(kept, calib, image, positive, ignore));
  }
  if (flickering != nullptr) *flickering = flickered;
  return out;
}

std::vector<KittiObject> false_positives(const std::vector<Detection>& detections,
                                         const std::vector<KittiObject>& labels, const Calibration& calib,
                                         ImageSize image, double min_score, double clearance) {
  if (!(min_score >= 0 && min_score <= 1 && clearance >= 0)) {
    throw invalid_input("false positives: need a score in [0, 1] and a clearance >= 0, got " +
                        std::to_string(min_score) + " and " + std::to_string(clearance));
  }
  std::vector<Detection> confident;
  for (const Detection& d : detections)
    if (d.score >= min_score) confident.push_back(d);
  std::vector<KittiObject> out;
  for (const KittiObject& o : detections_to_kitti(confident, calib, image)) {
    bool clear = true;
    const double u = (o.bbox.x1 + o.bbox.x2) / 2, v = (o.bbox.y1 + o.bbox.y2) / 2;
    for (const KittiObject& l : labels) {
      // Camera frame: x right, z forward, so the bird's eye view is (x, z).
      if (l.is_dontcare())
        clear = clear && !(u >= l.bbox.x1 && u <= l.bbox.x2 && v >= l.bbox.y1 && v <= l.bbox.y2);
      else
        clear = clear && std::hypot(o.box.x - l.box.x, o.box.z - l.box.z) > clearance;
    }
    if (clear) out.push_back(o);
  }
  return out;
}

}  // namespace voxeld
