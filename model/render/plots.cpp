#include "render/plots.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "common/error.h"

namespace voxeld {

namespace {

constexpr int kWidth = 720, kHeight = 480;
constexpr int kLeft = 70, kRight = 20, kTop = 40, kBottom = 55;

// Eight distinguishable colours (BGR): a loss plot of a two-stage model has eight series.
const cv::Scalar kPalette[] = {{200, 120, 30}, {40, 160, 40}, {40, 40, 210},   {160, 60, 160},
                               {30, 160, 200}, {20, 20, 20},  {150, 150, 150}, {170, 170, 0}};

struct Frame {
  PlotAxes axes;
  cv::Mat image{kHeight, kWidth, CV_8UC3, cv::Scalar(255, 255, 255)};

  double map_y(double y) const {
    if (axes.log_y) {
      const double lo = std::log10(axes.y_min), hi = std::log10(axes.y_max);
      y = (std::log10(std::max(y, axes.y_min)) - lo) / (hi - lo);
    } else {
      y = (y - axes.y_min) / (axes.y_max - axes.y_min);
    }
    return kHeight - kBottom - y * (kHeight - kTop - kBottom);
  }
  cv::Point2d to_pixel(double x, double y) const {
    const double px = kLeft + (x - axes.x_min) / (axes.x_max - axes.x_min) * (kWidth - kLeft - kRight);
    return {px, map_y(y)};
  }

  void draw_axes() {
    const cv::Scalar grid(225, 225, 225), ink(40, 40, 40);
    char text[32];
    for (int k = 0; k <= 10; ++k) {
      const double x = axes.x_min + (axes.x_max - axes.x_min) * k / 10.0;
      cv::line(image, to_pixel(x, axes.y_min), to_pixel(x, axes.y_max), grid, 1);
      // Integer ticks on wide axes (frame indices, epochs), three decimals on narrow ones (recall).
      if (axes.x_max - axes.x_min >= 10)
        std::snprintf(text, sizeof(text), "%.0f", x);
      else
        std::snprintf(text, sizeof(text), "%g", std::round(x * 1000) / 1000);
      cv::putText(image, text, to_pixel(x, axes.y_min) + cv::Point2d(-10, 18), cv::FONT_HERSHEY_SIMPLEX, 0.4, ink, 1,
                  cv::LINE_AA);
    }
    const int y_steps = 5;
    for (int k = 0; k <= y_steps; ++k) {
      const double y =
          axes.log_y
              ? std::pow(10.0, std::log10(axes.y_min) + (std::log10(axes.y_max) - std::log10(axes.y_min)) * k / y_steps)
              : axes.y_min + (axes.y_max - axes.y_min) * k / y_steps;
      cv::line(image, to_pixel(axes.x_min, y), to_pixel(axes.x_max, y), grid, 1);
      std::snprintf(text, sizeof(text), "%.3g", y);
      cv::putText(image, text, to_pixel(axes.x_min, y) + cv::Point2d(-60, 4), cv::FONT_HERSHEY_SIMPLEX, 0.4, ink, 1,
                  cv::LINE_AA);
    }
    cv::rectangle(image, to_pixel(axes.x_min, axes.y_max), to_pixel(axes.x_max, axes.y_min), ink, 1);
    // Above the y label, which may be wider than the left margin.
    cv::putText(image, axes.title, {kLeft, 17}, cv::FONT_HERSHEY_SIMPLEX, 0.55, ink, 1, cv::LINE_AA);
    cv::putText(image, axes.x_label, {kWidth / 2 - 30, kHeight - 12}, cv::FONT_HERSHEY_SIMPLEX, 0.45, ink, 1,
                cv::LINE_AA);
    cv::putText(image, axes.y_label, {5, kTop - 8}, cv::FONT_HERSHEY_SIMPLEX, 0.45, ink, 1, cv::LINE_AA);
  }

  std::vector<unsigned char> encode() const {
    std::vector<unsigned char> png;
    if (!cv::imencode(".png", image, png)) throw Error(Error::Kind::Internal, "PNG encoding failed");
    return png;
  }
};

void check_axes(const PlotAxes& a) {
  if (!(a.x_max > a.x_min) || !(a.y_max > a.y_min)) throw invalid_input("plot: empty axis range");
  if (a.log_y && !(a.y_min > 0)) throw invalid_input("plot: a log axis needs y_min > 0");
}

}  // namespace

std::vector<unsigned char> render_line_plot_png(const PlotAxes& axes, const std::vector<PlotSeries>& series) {
  check_axes(axes);
  Frame f{axes};
  f.draw_axes();
  for (size_t s = 0; s < series.size(); ++s) {
    const PlotSeries& line = series[s];
    if (line.x.size() != line.y.size())
      throw invalid_input("plot: series '" + line.label + "' has x and y of different lengths");
    const cv::Scalar colour = kPalette[s % (sizeof(kPalette) / sizeof(kPalette[0]))];
    std::vector<cv::Point> points;
    for (size_t i = 0; i < line.x.size(); ++i) {
      if (std::isfinite(line.y[i])) points.emplace_back(f.to_pixel(line.x[i], line.y[i]));
    }
    if (points.size() > 1) cv::polylines(f.image, points, false, colour, 2, cv::LINE_AA);
    const cv::Point legend(kWidth - kRight - 300, kTop + 18 + static_cast<int>(s) * 18);
    cv::line(f.image, legend, legend + cv::Point(20, 0), colour, 2, cv::LINE_AA);
    cv::putText(f.image, line.label, legend + cv::Point(26, 4), cv::FONT_HERSHEY_SIMPLEX, 0.42, {40, 40, 40}, 1,
                cv::LINE_AA);
  }
  return f.encode();
}

std::vector<unsigned char> render_iou_scatter_png(const std::string& title, const std::vector<double>& iou, double good,
                                                  double failed) {
  PlotAxes axes{title, "frame", "IoU", 0, std::max<double>(1.0, static_cast<double>(iou.size())), 0, 1, false};
  Frame f{axes};
  f.draw_axes();
  cv::line(f.image, f.to_pixel(axes.x_min, good), f.to_pixel(axes.x_max, good), {40, 160, 40}, 1, cv::LINE_AA);
  cv::line(f.image, f.to_pixel(axes.x_min, failed), f.to_pixel(axes.x_max, failed), {40, 40, 210}, 1, cv::LINE_AA);
  char text[64];
  std::snprintf(text, sizeof(text), "good > %.2f", good);
  cv::putText(f.image, text, f.to_pixel(axes.x_max, good) + cv::Point2d(-110, -5), cv::FONT_HERSHEY_SIMPLEX, 0.4,
              {40, 160, 40}, 1, cv::LINE_AA);
  std::snprintf(text, sizeof(text), "failed < %.2f", failed);
  cv::putText(f.image, text, f.to_pixel(axes.x_max, failed) + cv::Point2d(-110, 14), cv::FONT_HERSHEY_SIMPLEX, 0.4,
              {40, 40, 210}, 1, cv::LINE_AA);
  for (size_t i = 0; i < iou.size(); ++i) {
    const cv::Point2d p = f.to_pixel(static_cast<double>(i) + 0.5, iou[i]);
    if (iou[i] < failed) {
      cv::drawMarker(f.image, p, {40, 40, 210}, cv::MARKER_TILTED_CROSS, 8, 2, cv::LINE_AA);
    } else {
      cv::circle(f.image, p, 3, iou[i] > good ? cv::Scalar(40, 160, 40) : cv::Scalar(30, 140, 220), -1, cv::LINE_AA);
    }
  }
  return f.encode();
}

}  // namespace voxeld
