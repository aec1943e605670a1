// The plots of an evaluation's curves (through OpenCV, render/plots.h): apart from eval_report.h so that scoring
// and its tables link without the image libraries (the `voxeld` front, server/front.cpp).
#pragma once

#include <string>
#include <vector>

#include "eval/kitti_eval.h"

namespace voxeld::eval {

// Writes DIR/<set>_<class>_<metric>.png (precision against recall, one line a difficulty) for every evaluated
// curve, and DIR/per_frame_iou.png. Returns the paths written.
std::vector<std::string> write_plots(const std::string& dir, const std::vector<EvalResult>& results,
                                     const PerFrameIou& iou);

}  // namespace voxeld::eval
