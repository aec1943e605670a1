#include "eval/eval_plots.h"

#include <cstdio>
#include <filesystem>

#include "common/error.h"
#include "render/plots.h"
#include "render/render.h"

namespace fs = std::filesystem;

namespace voxeld::eval {

std::vector<std::string> write_plots(const std::string& dir, const std::vector<EvalResult>& results,
                                     const PerFrameIou& iou) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec || !fs::is_directory(dir)) throw io_error(dir + ": cannot create plot directory");
  std::vector<std::string> written;
  std::vector<double> recall(kRecallPoints);
  for (int k = 0; k < kRecallPoints; ++k) recall[static_cast<size_t>(k)] = k / 40.0;
  for (const EvalResult& r : results) {
    for (const ClassResult& c : r.classes) {
      for (Metric m : {Metric::Bbox, Metric::Bev, Metric::ThreeD, Metric::Aos}) {
        const size_t mi = static_cast<size_t>(m);
        if (!c.evaluated[mi]) continue;
        std::vector<PlotSeries> series;
        for (int d = 0; d < 3; ++d) {
          const Curve& curve = c.curves[mi][static_cast<size_t>(d)];
          char label[96];
          std::snprintf(label, sizeof(label), "%s: AP40 %.2f, AP11 %.2f", difficulty_name(static_cast<Difficulty>(d)),
                        curve.ap40, curve.ap11);
          series.push_back({label, recall, std::vector<double>(curve.precision.begin(), curve.precision.end())});
        }
        char title[128];
        std::snprintf(title, sizeof(title), "%s %s, IoU %.2f (%s set)", c.thresholds.name.c_str(), metric_name(m),
                      c.thresholds.overlap[m == Metric::Aos ? 0 : mi], r.overlap_set.c_str());
        const PlotAxes axes{title, "recall", m == Metric::Aos ? "orientation similarity" : "precision", 0, 1, 0,
                            1.02,  false};
        const std::string path =
            (fs::path(dir) / (r.overlap_set + "_" + c.thresholds.name + "_" + metric_name(m) + ".png")).string();
        write_png(path, render_line_plot_png(axes, series));
        written.push_back(path);
      }
    }
  }
  std::vector<double> per_frame;
  for (const FrameIou& f : iou.frames) per_frame.push_back(f.mean);
  char title[128];
  std::snprintf(title, sizeof(title), "3D IoU per frame (moderate cars), mean %.3f", iou.mean_over_frames);
  const std::string path = (fs::path(dir) / "per_frame_iou.png").string();
  write_png(path, render_iou_scatter_png(title, per_frame));
  written.push_back(path);
  return written;
}

}  // namespace voxeld::eval
