#include "net/train_plots.h"

#include <algorithm>

#include "render/plots.h"
#include "render/render.h"

namespace voxeld::train {

void write_loss_plot(const std::string& path, const std::vector<EpochRecord>& epochs,
                     const std::vector<LossPoint>& train_points) {
  PlotSeries total{"train total", {}, {}}, pos{"train positive cls", {}, {}}, neg{"train negative cls", {}, {}},
      reg{"train regression", {}, {}}, dir{"train direction", {}, {}}, val{"val total", {}, {}},
      roi_conf{"train RoI confidence", {}, {}}, roi_reg{"train RoI regression", {}, {}};
  double hi = 1e-3, lo = 1e9;
  auto add = [&](PlotSeries& s, double x, double y) {
    if (!(y > 0)) return;
    s.x.push_back(x), s.y.push_back(y);
    hi = std::max(hi, y), lo = std::min(lo, y);
  };
  for (const LossPoint& p : train_points) {
    add(total, p.epoch, p.total), add(pos, p.epoch, p.positive), add(neg, p.epoch, p.negative);
    add(reg, p.epoch, p.regression), add(dir, p.epoch, p.direction);
    add(roi_conf, p.epoch, p.roi_confidence), add(roi_reg, p.epoch, p.roi_regression);
  }
  for (const EpochRecord& e : epochs)
    if (e.validated) add(val, e.epoch, e.val_loss);
  if (lo > hi) lo = hi / 10;  // nothing logged yet
  const double x_max = std::max(1.0, train_points.empty() ? 1.0 : train_points.back().epoch);
  PlotAxes axes{"losses (per component) and validation loss",
                "epoch",
                "loss",
                0,
                x_max,
                std::max(1e-3, lo * 0.8),
                hi * 1.2,
                true};
  std::vector<PlotSeries> series = {total, pos, neg, reg};
  for (const PlotSeries* optional : {&dir, &roi_conf, &roi_reg, &val})  // val: only where it was validated
    if (!optional->x.empty()) series.push_back(*optional);
  write_png(path, render_line_plot_png(axes, series));
}

// The learning curve: each validation's moderate 3D and BEV AP40 against the training samples seen, Car and every
// other class the model detects.
void write_validation_plot(const std::string& path, const std::vector<EpochRecord>& epochs) {
  std::vector<PlotSeries> series;
  auto curve = [&](const std::string& name) -> PlotSeries& {
    for (PlotSeries& s : series)
      if (s.label == name) return s;
    series.push_back({name, {}, {}});
    return series.back();
  };
  double x_max = 1;
  for (const EpochRecord& e : epochs) {
    if (!e.validated) continue;
    const double x = static_cast<double>(e.samples);
    x_max = std::max(x_max, x);
    for (const EpochRecord::ClassFigures& f : e.moderate) {
      PlotSeries& d3 = curve(f.name + " 3D AP40");
      d3.x.push_back(x), d3.y.push_back(f.ap40_3d);
      PlotSeries& bev = curve(f.name + " BEV AP40");
      bev.x.push_back(x), bev.y.push_back(f.ap40_bev);
    }
  }
  if (series.empty()) return;
  PlotAxes axes{"validation (moderate, strict IoU) against samples seen",
                "training samples",
                "AP40 (%)",
                0,
                x_max,
                0,
                100,
                false};
  write_png(path, render_line_plot_png(axes, series));
}

}  // namespace voxeld::train
