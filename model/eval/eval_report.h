// Human-readable output of an evaluation: the AP table (the plots of its curves are in eval/eval_plots.h).
#pragma once

#include <string>

#include "eval/kitti_eval.h"

namespace voxeld::eval {

// A fixed-width table: one row a class and metric, AP40 and AP11 for easy / moderate / hard, the IoU threshold
// and ground-truth counts, headed with the overlap set's name.
std::string format_table(const EvalResult& result);
std::string format_per_frame_iou(const PerFrameIou& iou);
// One line a range band: moderate cars, the share reaching 3D and BEV IoU 0.7, the length and along-ray errors.
std::string format_car_box_precision(const std::vector<CarRangeBand>& bands);

}  // namespace voxeld::eval
