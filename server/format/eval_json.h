// JSON of an evaluation, shared by `voxeld eval --json` and the server's eval jobs:
//   {"frames", "frames_without_results", "recall_points": 41, "ap_definition",
//    "strict" | "lenient": {CLASS: {"iou_thresholds": {"bbox", "bev", "3d"}, "num_gt": {DIFFICULTY: n},
//                                   "not_evaluated": [METRIC...],
//                                   METRIC: {DIFFICULTY: {"AP11", "AP40", "precision": [41],
//                                                         with a bootstrap "AP11_interval", "AP40_interval"}}}},
//    "bootstrap" (with one): {"samples", "level", "seed", "method"},
//    "per_frame_iou": {"mean", "num_cars", "frames_without_overlap", "frames": [{"id", "mean", "best_iou"}],
//                      "by_range": [{"range": [from, to], "cars", "reach_3d_0.7", "reach_bev_0.7", "overlapped",
//                                    "length_error", "abs_length_error", "along_ray_error"}]}
//    (by_range: eval::car_box_precision_by_range, moderate cars by range band)
// METRIC is bbox, bev, 3d or aos; DIFFICULTY easy, moderate or hard; AP values in percent.
#pragma once

#include <nlohmann/json.hpp>
#include <vector>

#include "eval/kitti_eval.h"

namespace voxeld::format {

nlohmann::json eval_json(const std::vector<eval::EvalResult>& results, const eval::PerFrameIou& iou,
                         const std::vector<std::string>& frames_without_results);

}  // namespace voxeld::format
