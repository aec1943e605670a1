#include "eval/eval_report.h"

#include <cstdio>
#include <filesystem>

#include "common/error.h"
#include "render/plots.h"
#include "render/render.h"

namespace fs = std::filesystem;

namespace voxeld::eval {

std::string format_table(const EvalResult& r) {
  std::string out;
  char line[256];
  std::snprintf(line, sizeof(line), "KITTI evaluation, IoU set '%s'%s, %d frames, 41 recall points\n",
                r.overlap_set.c_str(), r.overlap_set == "strict" ? " (official)" : "", r.num_frames);
  out += line;
  out += "AP40 = mean precision at recall points 1..40; AP11 = mean at points 0, 4, ..., 40 (both in %)\n";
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
  return line;
}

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
