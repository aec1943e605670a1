// Human-readable output of an evaluation: the AP table, and the plots of its curves.
#pragma once

#include <string>

#include "eval/kitti_eval.h"

namespace voxeld::eval {

// A fixed-width table: one row a class and metric, AP40 and AP11 for easy / moderate / hard, the IoU threshold
// and ground-truth counts, headed with the overlap set's name.
std::string format_table(const EvalResult& result);
std::string format_per_frame_iou(const PerFrameIou& iou);

// Writes DIR/<set>_<class>_<metric>.png (precision against recall, one line a difficulty) for every evaluated
// curve, and DIR/per_frame_iou.png. Returns the paths written.
std::vector<std::string> write_plots(const std::string& dir, const std::vector<EvalResult>& results,
                                     const PerFrameIou& iou);

}  // namespace voxeld::eval
