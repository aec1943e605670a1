// Human-readable output of an evaluation: the AP table (the plots of its curves are in eval/eval_plots.h).
#pragma once

#include <string>

#include "eval/kitti_eval.h"

namespace voxeld::eval {

// A fixed-width table: one row a class and metric, AP40 and AP11 for easy / moderate / hard, the IoU threshold
// and ground-truth counts, headed with the overlap set's name.
std::string format_table(const EvalResult& result);
std::string format_per_frame_iou(const PerFrameIou& iou);

}  // namespace voxeld::eval
