// Plots for evaluation and training reports (precision-recall curves, per-frame IoU, loss curves), drawn with
// OpenCV like the frame pictures so no plotting stack is needed.
#pragma once

#include <string>
#include <vector>

namespace voxeld {

struct PlotSeries {
  std::string label;
  std::vector<double> x, y;
};

struct PlotAxes {
  std::string title, x_label, y_label;
  double x_min = 0, x_max = 1, y_min = 0, y_max = 1;
  bool log_y = false;
};

// Lines with a legend; PNG bytes.
std::vector<unsigned char> render_line_plot_png(const PlotAxes& axes, const std::vector<PlotSeries>& series);

// One dot a frame (x = frame index, y = IoU), with the "good" and "failed" lines and failures marked, like the
// seed's Fig. 6/7.
std::vector<unsigned char> render_iou_scatter_png(const std::string& title, const std::vector<double>& iou_per_frame,
                                                  double good = 0.7, double failed = 0.45);

}  // namespace voxeld
