#include "format/eval_json.h"

namespace voxeld::format {

using nlohmann::json;

json eval_json(const std::vector<eval::EvalResult>& results, const eval::PerFrameIou& iou,
               const std::vector<std::string>& frames_without_results) {
  using eval::Metric;
  json out;
  out["frames"] = results.empty() ? 0 : results.front().num_frames;
  out["frames_without_results"] = frames_without_results;
  out["recall_points"] = eval::kRecallPoints;
  out["ap_definition"] = {{"AP40", "mean precision at recall points 1..40 of 41, percent"},
                          {"AP11", "mean precision at recall points 0, 4, ..., 40 of 41, percent"}};
  if (!results.empty() && results.front().bootstrap_samples > 0) {
    const eval::EvalResult& r = results.front();
    out["bootstrap"] = {{"samples", r.bootstrap_samples},
                        {"level", r.bootstrap_level},
                        {"seed", r.bootstrap_seed},
                        {"method",
                         "the frames drawn with replacement (sample b from std::mt19937_64 seeded seed + b), every AP "
                         "of each sample; the interval is the central level of them (percentiles, linear "
                         "interpolation)"}};
  }
  for (const eval::EvalResult& r : results) {
    json set = json::object();
    for (const eval::ClassResult& c : r.classes) {
      json cls;
      cls["iou_thresholds"] = {
          {"bbox", c.thresholds.overlap[0]}, {"bev", c.thresholds.overlap[1]}, {"3d", c.thresholds.overlap[2]}};
      cls["num_gt"] = {{"easy", c.num_gt[0]}, {"moderate", c.num_gt[1]}, {"hard", c.num_gt[2]}};
      // What a perfect detector scores on these counts (the devkit's sampling caps AP on 40 objects or fewer).
      for (int d = 0; d < 3; ++d) {
        const eval::Curve ceiling = eval::ap_ceiling(c.num_gt[static_cast<size_t>(d)]);
        cls["ceiling"][eval::difficulty_name(static_cast<eval::Difficulty>(d))] = {{"AP11", ceiling.ap11},
                                                                                   {"AP40", ceiling.ap40}};
      }
      cls["not_evaluated"] = json::array();
      for (Metric m : {Metric::Bbox, Metric::Bev, Metric::ThreeD, Metric::Aos}) {
        const size_t mi = static_cast<size_t>(m);
        if (!c.evaluated[mi]) {
          cls["not_evaluated"].push_back(eval::metric_name(m));
          continue;
        }
        json metric;
        for (int d = 0; d < 3; ++d) {
          const eval::Curve& curve = c.curves[mi][static_cast<size_t>(d)];
          json figures = {{"AP11", curve.ap11}, {"AP40", curve.ap40}, {"precision", curve.precision}};
          if (m != Metric::Aos) figures["recall_at_1_false_a_frame"] = curve.recall_at_one_false_a_frame;
          if (r.bootstrap_samples > 0) {
            const eval::ApInterval& a40 = c.ap40_interval[mi][static_cast<size_t>(d)];
            const eval::ApInterval& a11 = c.ap11_interval[mi][static_cast<size_t>(d)];
            figures["AP40_interval"] = {a40.low, a40.high};
            figures["AP11_interval"] = {a11.low, a11.high};
          }
          metric[eval::difficulty_name(static_cast<eval::Difficulty>(d))] = figures;
        }
        cls[eval::metric_name(m)] = metric;
      }
      set[c.thresholds.name] = cls;
    }
    out[r.overlap_set] = set;
  }
  json frames = json::array();
  for (const eval::FrameIou& f : iou.frames)
    frames.push_back({{"id", f.id}, {"mean", f.mean}, {"best_iou", f.best_iou}});
  json by_range = json::array();
  for (const eval::CarRangeBand& b : iou.by_range)
    by_range.push_back({{"range", {b.from, b.to}},
                        {"cars", b.cars},
                        {"reach_3d_0.7", b.reach_3d},
                        {"reach_bev_0.7", b.reach_bev},
                        {"overlapped", b.overlapped},
                        {"length_error", b.length_error},
                        {"abs_length_error", b.abs_length_error},
                        {"along_ray_error", b.along_ray_error}});
  out["per_frame_iou"] = {{"mean", iou.mean_over_frames},
                          {"num_cars", iou.num_cars},
                          {"frames_without_overlap", iou.frames_without_overlap},
                          {"frames", frames},
                          {"by_range", by_range}};
  return out;
}

}  // namespace voxeld::format
