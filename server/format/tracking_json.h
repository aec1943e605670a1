// JSON of a tracking evaluation, shared by `voxeld eval-tracking --json` and the server's eval-tracking jobs:
//   {"sequences": [NAME...], "kitti_devkit" and/or "trackeval":
//      {"classes": {CLASS: FIGURES}, "per_sequence": {NAME: {CLASS: FIGURES}}}}
// CLASS is car or pedestrian. The devkit's FIGURES are its summary (fractions: 1.0 = 100 %) with "evaluated" and,
// where it skips a class, "message"; TrackEval's are its COMBINED row (fractions; the HOTA family the mean over
// the 19 alphas) and "per_alpha".
#pragma once

#include <nlohmann/json.hpp>

#include "eval/tracking_eval.h"

namespace voxeld::format {

nlohmann::json devkit_tracking_json(const eval::DevkitTrackingResult& r);
nlohmann::json trackeval_json(const eval::TrackEvalResult& r, bool per_alpha);

}  // namespace voxeld::format
