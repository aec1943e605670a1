// A box in an image: what KITTI's 2D labels, projected 3D boxes and the evaluation's 2D overlap share. Geometry, not
// KITTI: kitti/label.h carries one, and the overlap kernels (geometry/iou.h) take it without knowing labels.
#pragma once

namespace voxeld {

struct Box2D {
  double x1 = 0, y1 = 0, x2 = 0, y2 = 0;  // left, top, right, bottom in pixels
  double width() const { return x2 - x1; }
  double height() const { return y2 - y1; }
  double area() const { return width() > 0 && height() > 0 ? width() * height() : 0.0; }
};

double iou_2d(const Box2D& a, const Box2D& b);

}  // namespace voxeld
