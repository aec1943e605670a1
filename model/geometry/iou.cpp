#include "geometry/iou.h"

#include <algorithm>
#include <array>
#include <cmath>

#include "common/error.h"

namespace voxeld {

namespace {

struct Vec2 {
  double x, y;
};

using Quad = std::array<Vec2, 4>;

// Corners in counter-clockwise order (any rotation keeps the order).
Quad corners(const Rect2D& r) {
  const double c = std::cos(r.angle), s = std::sin(r.angle);
  const double hl = r.length / 2, hw = r.width / 2;
  const double local[4][2] = {{hl, hw}, {-hl, hw}, {-hl, -hw}, {hl, -hw}};
  Quad q;
  for (int i = 0; i < 4; ++i)
    q[i] = {r.cx + c * local[i][0] - s * local[i][1], r.cy + s * local[i][0] + c * local[i][1]};
  return q;
}

double cross(const Vec2& o, const Vec2& a, const Vec2& b) {
  return (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
}

// Clips the convex polygon `subject` (up to 8 vertices after clipping by a quad) by each edge of the convex CCW quad.
double clipped_area(const Quad& subject_quad, const Quad& clip) {
  // A convex quad clipped by 4 half-planes has at most 8 vertices.
  std::array<Vec2, 16> buffer_a{}, buffer_b{};
  int n = 4;
  for (int i = 0; i < 4; ++i) buffer_a[static_cast<size_t>(i)] = subject_quad[static_cast<size_t>(i)];
  Vec2* input = buffer_a.data();
  Vec2* output = buffer_b.data();
  for (int e = 0; e < 4 && n > 0; ++e) {
    const Vec2& p = clip[static_cast<size_t>(e)];
    const Vec2& q = clip[static_cast<size_t>((e + 1) % 4)];
    int m = 0;
    for (int i = 0; i < n; ++i) {
      const Vec2& cur = input[i];
      const Vec2& prev = input[(i + n - 1) % n];
      const double d_cur = cross(p, q, cur), d_prev = cross(p, q, prev);
      const bool in_cur = d_cur >= 0, in_prev = d_prev >= 0;
      if (in_cur != in_prev) {
        const double t = d_prev / (d_prev - d_cur);
        output[m++] = {prev.x + t * (cur.x - prev.x), prev.y + t * (cur.y - prev.y)};
      }
      if (in_cur) output[m++] = cur;
    }
    std::swap(input, output);
    n = m;
  }
  double area = 0;
  for (int i = 0; i < n; ++i) {
    const Vec2& a = input[i];
    const Vec2& b = input[(i + 1) % n];
    area += a.x * b.y - a.y * b.x;
  }
  return std::max(0.0, area / 2);
}

void validate_rect(const Rect2D& r) {
  if (!(std::isfinite(r.cx) && std::isfinite(r.cy) && std::isfinite(r.angle))) {
    throw invalid_input("rotated box: centre or angle is not finite");
  }
  if (!(r.length > 0 && r.width > 0) || !std::isfinite(r.length) || !std::isfinite(r.width)) {
    throw invalid_input("rotated box: sizes must be positive and finite, got " + std::to_string(r.length) + " x " +
                        std::to_string(r.width));
  }
}

double intersection_unchecked(const Rect2D& a, const Rect2D& b) {
  // Circumscribed circles apart: no overlap, and most pairs in a scene end here.
  const double ra = std::hypot(a.length, a.width) / 2, rb = std::hypot(b.length, b.width) / 2;
  const double dx = a.cx - b.cx, dy = a.cy - b.cy;
  if (dx * dx + dy * dy > (ra + rb) * (ra + rb)) return 0.0;
  return clipped_area(corners(a), corners(b));
}

double iou_from(double inter, double area_a, double area_b) {
  const double uni = area_a + area_b - inter;
  return uni > 0 ? std::min(1.0, inter / uni) : 0.0;
}

double height_overlap(const Box3D& a, const Box3D& b) {
  const double top = std::min(a.z + a.dz / 2, b.z + b.dz / 2);
  const double bottom = std::max(a.z - a.dz / 2, b.z - b.dz / 2);
  return std::max(0.0, top - bottom);
}

double bev_iou_unchecked(const Box3D& a, const Box3D& b) {
  return iou_from(intersection_unchecked(bev_rect(a), bev_rect(b)), a.dx * a.dy, b.dx * b.dy);
}

double iou_3d_unchecked(const Box3D& a, const Box3D& b) {
  const double h = height_overlap(a, b);
  if (h <= 0) return 0.0;
  const double inter = intersection_unchecked(bev_rect(a), bev_rect(b)) * h;
  return iou_from(inter, a.dx * a.dy * a.dz, b.dx * b.dy * b.dz);
}

template <typename Fn>
Eigen::MatrixXd pairwise(const std::vector<Box3D>& a, const std::vector<Box3D>& b, Fn fn) {
  for (const Box3D& box : a) box.validate();
  for (const Box3D& box : b) box.validate();
  const auto rows = static_cast<Eigen::Index>(a.size()), cols = static_cast<Eigen::Index>(b.size());
  Eigen::MatrixXd out(rows, cols);
#pragma omp parallel for schedule(static)
  for (Eigen::Index i = 0; i < rows; ++i) {
    for (Eigen::Index j = 0; j < cols; ++j) out(i, j) = fn(a[static_cast<size_t>(i)], b[static_cast<size_t>(j)]);
  }
  return out;
}

}  // namespace

double rotated_intersection_area(const Rect2D& a, const Rect2D& b) {
  validate_rect(a);
  validate_rect(b);
  return intersection_unchecked(a, b);
}

double rotated_iou(const Rect2D& a, const Rect2D& b) {
  return iou_from(rotated_intersection_area(a, b), a.length * a.width, b.length * b.width);
}

Rect2D bev_rect(const Box3D& box) {
  return {box.x, box.y, box.dx, box.dy, box.heading};
}

double bev_iou(const Box3D& a, const Box3D& b) {
  a.validate();
  b.validate();
  return bev_iou_unchecked(a, b);
}

double iou_3d(const Box3D& a, const Box3D& b) {
  a.validate();
  b.validate();
  return iou_3d_unchecked(a, b);
}

Eigen::MatrixXd bev_iou_matrix(const std::vector<Box3D>& a, const std::vector<Box3D>& b) {
  return pairwise(a, b, bev_iou_unchecked);
}

Eigen::MatrixXd iou_3d_matrix(const std::vector<Box3D>& a, const std::vector<Box3D>& b) {
  return pairwise(a, b, iou_3d_unchecked);
}

double iou_2d(const Box2D& a, const Box2D& b) {
  const double iw = std::min(a.x2, b.x2) - std::max(a.x1, b.x1);
  const double ih = std::min(a.y2, b.y2) - std::max(a.y1, b.y1);
  if (iw <= 0 || ih <= 0) return 0.0;
  const double inter = iw * ih;
  const double uni = a.area() + b.area() - inter;
  return uni > 0 ? inter / uni : 0.0;
}

Eigen::MatrixXd iou_2d_matrix(const std::vector<Box2D>& a, const std::vector<Box2D>& b) {
  Eigen::MatrixXd out(static_cast<Eigen::Index>(a.size()), static_cast<Eigen::Index>(b.size()));
  for (size_t i = 0; i < a.size(); ++i)
    for (size_t j = 0; j < b.size(); ++j)
      out(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) = iou_2d(a[i], b[j]);
  return out;
}

}  // namespace voxeld
