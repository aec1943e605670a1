#include "eval/eval_report.h"

#include <algorithm>
#include <cstdio>

#include "common/error.h"

namespace voxeld::eval {

std::string format_table(const EvalResult& r) {
  std::string out;
  char line[256];
  std::snprintf(line, sizeof(line), "KITTI evaluation, IoU set '%s'%s, %d frames, 41 recall points\n",
                r.overlap_set.c_str(), r.overlap_set == "strict" ? " (official)" : "", r.num_frames);
  out += line;
  out += "AP40 = mean precision at recall points 1..40; AP11 = mean at points 0, 4, ..., 40 (both in %)\n";
  if (r.bootstrap_samples > 0) {
    std::snprintf(line, sizeof(line),
                  "intervals: %.0f%% of %d bootstrap samples of the %d frames (drawn with replacement, seed %llu)\n",
                  100 * r.bootstrap_level, r.bootstrap_samples, r.num_frames,
                  static_cast<unsigned long long>(r.bootstrap_seed));
    out += line;
  }
  std::snprintf(line, sizeof(line), "%-11s %-6s %5s | %7s %8s %7s | %7s %8s %7s | %5s %5s %5s\n", "class", "metric",
                "IoU", "AP40 E", "AP40 M", "AP40 H", "AP11 E", "AP11 M", "AP11 H", "GT E", "GT M", "GT H");
  out += line;
  for (const ClassResult& c : r.classes) {
    for (Metric m : {Metric::Bbox, Metric::Bev, Metric::ThreeD, Metric::Aos}) {
      const size_t mi = static_cast<size_t>(m);
      const double iou = c.thresholds.overlap[m == Metric::Aos ? 0 : mi];
      if (!c.evaluated[mi]) {
        std::snprintf(line, sizeof(line), "%-11s %-6s %5.2f | not evaluated (no %s detection provides it)\n",
                      c.thresholds.name.c_str(), metric_name(m), iou, c.thresholds.name.c_str());
        out += line;
        continue;
      }
      const auto& k = c.curves[mi];
      std::snprintf(line, sizeof(line), "%-11s %-6s %5.2f | %7.2f %8.2f %7.2f | %7.2f %8.2f %7.2f | %5d %5d %5d\n",
                    c.thresholds.name.c_str(), metric_name(m), iou, k[0].ap40, k[1].ap40, k[2].ap40, k[0].ap11,
                    k[1].ap11, k[2].ap11, c.num_gt[0], c.num_gt[1], c.num_gt[2]);
      out += line;
      if (r.bootstrap_samples > 0) {
        const auto& a = c.ap40_interval[mi];
        std::snprintf(line, sizeof(line),
                      "%-11s %-6s %5s | AP40 %2.0f%% interval: E [%.2f, %.2f]  M [%.2f, %.2f]  H [%.2f, %.2f]\n", "",
                      "", "", 100 * r.bootstrap_level, a[0].low, a[0].high, a[1].low, a[1].high, a[2].low, a[2].high);
        out += line;
      }
    }
    if (c.evaluated[static_cast<size_t>(Metric::ThreeD)]) {
      const auto& k = c.curves[static_cast<size_t>(Metric::ThreeD)];
      std::snprintf(line, sizeof(line),
                    "%-11s %-6s %5.2f | 3D at 1 false a frame: E %.1f%%  M %.1f%%  H %.1f%% (of %d / %d / %d)\n",
                    c.thresholds.name.c_str(), "recall", c.thresholds.overlap[2], k[0].recall_at_one_false_a_frame,
                    k[1].recall_at_one_false_a_frame, k[2].recall_at_one_false_a_frame, c.num_gt[0], c.num_gt[1],
                    c.num_gt[2]);
      out += line;
    }
    // Where the devkit's sampling caps AP whatever the detector (40 objects or fewer): what a perfect one scores.
    const Curve e = ap_ceiling(c.num_gt[0]), m = ap_ceiling(c.num_gt[1]), h = ap_ceiling(c.num_gt[2]);
    if (std::min({e.ap40, m.ap40, h.ap40}) < 100) {
      std::snprintf(line, sizeof(line),
                    "%-11s %-6s %5s | %7.2f %8.2f %7.2f | %7.2f %8.2f %7.2f | %5d %5d %5d  (a perfect detector "
                    "on 40 objects or fewer)\n",
                    c.thresholds.name.c_str(), "ceiling", "-", e.ap40, m.ap40, h.ap40, e.ap11, m.ap11, h.ap11,
                    c.num_gt[0], c.num_gt[1], c.num_gt[2]);
      out += line;
    }
  }
  return out;
}

std::string format_per_frame_iou(const PerFrameIou& iou) {
  char line[256];
  std::snprintf(
      line, sizeof(line),
      "per-frame 3D IoU of the best Car detection for each moderate car: mean %.3f over %zu frames (%d cars); "
      "%zu frames with no overlap\n",
      iou.mean_over_frames, iou.frames.size(), iou.num_cars, iou.frames_without_overlap.size());
  return line + format_car_box_precision(iou.by_range);
}

std::string format_car_box_precision(const std::vector<CarRangeBand>& bands) {
  std::string out =
      "box precision of moderate cars by range (best detection; errors: detection minus label, + too "
      "long / too far along the ray):\n";
  for (const CarRangeBand& b : bands) {
    if (b.cars == 0) continue;
    char line[256];
    std::snprintf(line, sizeof(line),
                  "  %4.0f-%-4.0f m  %3d cars  3D IoU >= 0.7: %3d (%5.1f%%)  BEV IoU >= 0.7: %3d (%5.1f%%)  length "
                  "%+.2f m (|%.2f|)  along ray %+.2f m\n",
                  b.from, b.to, b.cars, b.reach_3d, b.cars ? 100.0 * b.reach_3d / b.cars : 0.0, b.reach_bev,
                  b.cars ? 100.0 * b.reach_bev / b.cars : 0.0, b.length_error, b.abs_length_error, b.along_ray_error);
    out += line;
  }
  return out;
}

}  // namespace voxeld::eval
