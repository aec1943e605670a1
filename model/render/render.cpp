#include "render/render.h"

#include "kitti/camera_geometry.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string_view>

#include "common/error.h"
#include "common/text.h"
#include "io/image_header.h"

namespace voxeld {

namespace {

cv::Scalar style_colour(BoxStyle style) {
  switch (style) {
    case BoxStyle::GroundTruth: return {80, 220, 80};  // green (BGR)
    case BoxStyle::Prediction: return {40, 80, 255};   // red-orange
    case BoxStyle::DontCare: return {160, 160, 160};   // grey
  }
  return {255, 255, 255};
}

std::string box_caption(const DrawBox& b) {
  if (!b.score) return b.label;
  char text[64];
  std::snprintf(text, sizeof(text), "%s %.2f", b.label.c_str(), *b.score);
  return text;
}

// A colour from a value in [0, 1] through OpenCV's turbo-like JET map.
cv::Vec3b colour_map(double t) {
  cv::Mat one(1, 1, CV_8UC1, cv::Scalar(static_cast<int>(std::clamp(t, 0.0, 1.0) * 255.0)));
  cv::Mat out;
  cv::applyColorMap(one, out, cv::COLORMAP_JET);
  return out.at<cv::Vec3b>(0, 0);
}

std::vector<cv::Vec3b> colour_table() {
  std::vector<cv::Vec3b> table(256);
  for (int i = 0; i < 256; ++i) table[static_cast<size_t>(i)] = colour_map(i / 255.0);
  return table;
}

std::vector<unsigned char> encode(const cv::Mat& image) {
  std::vector<unsigned char> png;
  if (!cv::imencode(".png", image, png)) throw Error(Error::Kind::Internal, "PNG encoding failed");
  return png;
}

}  // namespace

void BevOptions::validate() const {
  if (!(x_max > x_min) || !(y_max > y_min)) throw invalid_input("bird's-eye view: the range is empty");
  if (!(metres_per_pixel > 0.005)) throw invalid_input("bird's-eye view: metres_per_pixel must be > 0.005");
  const double pixels = (x_max - x_min) / metres_per_pixel * (y_max - y_min) / metres_per_pixel;
  if (pixels > 64e6) throw invalid_input("bird's-eye view: image larger than 64 Mpixel");
  if (!(grid_step > 0)) throw invalid_input("bird's-eye view: grid_step must be positive");
}

BevOptions bev_all_around(double radius) {
  BevOptions o;
  const double r = std::ceil(radius / o.grid_step) * o.grid_step;
  o.x_min = -r, o.x_max = r, o.y_min = -r, o.y_max = r;
  return o;
}

std::vector<unsigned char> render_bev_png(const PointCloud& cloud, const std::vector<DrawBox>& boxes,
                                          const BevOptions& o) {
  o.validate();
  const int rows = static_cast<int>(std::ceil((o.x_max - o.x_min) / o.metres_per_pixel));
  const int cols = static_cast<int>(std::ceil((o.y_max - o.y_min) / o.metres_per_pixel));
  cv::Mat image(rows, cols, CV_8UC3, cv::Scalar(18, 18, 18));
  // LiDAR (x, y) -> pixel: forward is up, left is left.
  auto to_pixel = [&](double x, double y) {
    return cv::Point2d((o.y_max - y) / o.metres_per_pixel, (o.x_max - x) / o.metres_per_pixel);
  };

  // Metric grid first so points draw over it.
  const cv::Scalar grid(60, 60, 60), grid_text(150, 150, 150);
  for (double x = std::ceil(o.x_min / o.grid_step) * o.grid_step; x <= o.x_max; x += o.grid_step) {
    const cv::Point2d a = to_pixel(x, o.y_max), b = to_pixel(x, o.y_min);
    cv::line(image, a, b, grid, 1, cv::LINE_AA);
    cv::putText(image, std::to_string(static_cast<int>(std::lround(x))) + " m", a + cv::Point2d(4, -4),
                cv::FONT_HERSHEY_SIMPLEX, 0.4, grid_text, 1, cv::LINE_AA);
  }
  for (double y = std::ceil(o.y_min / o.grid_step) * o.grid_step; y <= o.y_max; y += o.grid_step) {
    cv::line(image, to_pixel(o.x_max, y), to_pixel(o.x_min, y), grid, 1, cv::LINE_AA);
    cv::putText(image, std::to_string(static_cast<int>(std::lround(y))), to_pixel(o.x_min, y) + cv::Point2d(3, -6),
                cv::FONT_HERSHEY_SIMPLEX, 0.4, grid_text, 1, cv::LINE_AA);
  }

  static const std::vector<cv::Vec3b> kTable = colour_table();
  for (Eigen::Index i = 0; i < cloud.rows(); ++i) {
    const cv::Point2d p = to_pixel(cloud(i, 0), cloud(i, 1));
    const int c = static_cast<int>(p.x), r = static_cast<int>(p.y);
    if (c < 0 || r < 0 || c >= cols || r >= rows) continue;
    // Height -2.5 .. 1.5 m above the sensor's ground plane; reflectance 0 .. 1.
    const double t = o.color == PointColor::Height ? (cloud(i, 2) + 2.5) / 4.0 : cloud(i, 3);
    image.at<cv::Vec3b>(r, c) = kTable[static_cast<size_t>(std::clamp(t, 0.0, 1.0) * 255.0)];
  }

  for (const DrawBox& b : boxes) {
    const Corners3D corners = box_corners(b.box);
    std::vector<cv::Point> polygon;
    for (int k = 0; k < 4; ++k) polygon.push_back(to_pixel(corners(k, 0), corners(k, 1)));
    const cv::Scalar colour = style_colour(b.style);
    cv::polylines(image, polygon, true, colour, 2, cv::LINE_AA);
    // Heading: centre to the middle of the front face (corners 0 and 1).
    const cv::Point2d centre = to_pixel(b.box.x, b.box.y);
    const cv::Point2d front = to_pixel((corners(0, 0) + corners(1, 0)) / 2, (corners(0, 1) + corners(1, 1)) / 2);
    cv::line(image, centre, front, colour, 2, cv::LINE_AA);
    cv::putText(image, box_caption(b), polygon[0] + cv::Point(3, -3), cv::FONT_HERSHEY_SIMPLEX, 0.4, colour, 1,
                cv::LINE_AA);
  }
  return encode(image);
}

std::vector<unsigned char> render_camera_png(const std::string& image_path, const PointCloud* cloud,
                                             const std::vector<DrawBox>& boxes, const Calibration& calib) {
  // Decode from bytes so a missing or broken file is our error, not an empty Mat.
  const std::string bytes = text::read_file(image_path);
  check_image_header(bytes, image_path);  // its size from the header, before a decoder allocates it
  cv::Mat raw(1, static_cast<int>(bytes.size()), CV_8UC1, const_cast<char*>(bytes.data()));
  cv::Mat image = cv::imdecode(raw, cv::IMREAD_COLOR);
  if (image.empty()) throw parse_error(image_path, 0, "", "not a decodable image");

  if (cloud != nullptr) {
    static const std::vector<cv::Vec3b> kTable = colour_table();
    const Eigen::Matrix<double, 3, 4> to_image = calib.P[2] * calib.lidar_to_rect;
    for (Eigen::Index i = 0; i < cloud->rows(); ++i) {
      const Eigen::Vector4d p((*cloud)(i, 0), (*cloud)(i, 1), (*cloud)(i, 2), 1.0);
      const Eigen::Vector3d uvw = to_image * p;
      if (uvw.z() < 1.0) continue;
      const int u = static_cast<int>(uvw.x() / uvw.z()), v = static_cast<int>(uvw.y() / uvw.z());
      if (u < 0 || v < 0 || u >= image.cols || v >= image.rows) continue;
      // Near points red, far blue (depth 0 .. 60 m).
      cv::circle(image, {u, v}, 1, kTable[static_cast<size_t>(std::clamp(1.0 - uvw.z() / 60.0, 0.0, 1.0) * 255.0)], -1);
    }
  }

  for (const DrawBox& b : boxes) {
    const Corners3D corners = box_corners(b.box);
    Corners3D rect;
    for (int k = 0; k < 8; ++k) rect.row(k) = calib.lidar_to_camera(corners.row(k).transpose()).transpose();
    const cv::Scalar colour = style_colour(b.style);
    std::optional<cv::Point2d> caption_at;
    for (const ClippedEdge& e : clip_edges_to_near_plane(rect)) {
      const Eigen::Vector2d a = calib.camera_to_image(e.a), c = calib.camera_to_image(e.b);
      // The front face (corners 0, 1, 4, 5) thicker, so the heading reads in the image too.
      const bool front = (e.edge == 0 || e.edge == 4 || e.edge == 8 || e.edge == 9);
      cv::line(image, cv::Point2d(a.x(), a.y()), cv::Point2d(c.x(), c.y()), colour, front ? 3 : 1, cv::LINE_AA);
      if (!caption_at || a.y() < caption_at->y) caption_at = cv::Point2d(a.x(), a.y());
    }
    if (caption_at) {
      cv::putText(image, box_caption(b), *caption_at + cv::Point2d(0, -4), cv::FONT_HERSHEY_SIMPLEX, 0.45, colour, 1,
                  cv::LINE_AA);
    }
  }
  return encode(image);
}

void write_png(const std::string& path, const std::vector<unsigned char>& png) {
  text::write_file_atomic(path, std::string_view(reinterpret_cast<const char*>(png.data()), png.size()));
}

}  // namespace voxeld
