// Overlap kernels shared by anchor matching, NMS and the KITTI evaluation: exact convex-polygon intersection of
// rotated rectangles in double precision, 3D IoU as BEV intersection times height overlap, and N x M matrices.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "geometry/box2d.h"
#include "geometry/box3d.h"

namespace voxeld {

// A rotated rectangle in a plane: centre, side lengths along its own axes, rotation (counter-clockwise).
struct Rect2D {
  double cx = 0, cy = 0;
  double length = 0, width = 0;
  double angle = 0;
};

// Area of the intersection of two rotated rectangles (Sutherland-Hodgman clipping, exact up to rounding).
double rotated_intersection_area(const Rect2D& a, const Rect2D& b);
double rotated_iou(const Rect2D& a, const Rect2D& b);

// The BEV footprint of a LiDAR box: (x, y), (dx, dy), heading.
Rect2D bev_rect(const Box3D& box);

// IoU of two LiDAR-frame boxes in the bird's-eye view and in 3D. Both throw InvalidInput for a degenerate box
// (non-positive size, NaN or Inf), since a garbage box would silently poison matching.
double bev_iou(const Box3D& a, const Box3D& b);
double iou_3d(const Box3D& a, const Box3D& b);

// (N, M) matrices, rows = a, cols = b, computed in parallel (OpenMP).
Eigen::MatrixXd bev_iou_matrix(const std::vector<Box3D>& a, const std::vector<Box3D>& b);
Eigen::MatrixXd iou_3d_matrix(const std::vector<Box3D>& a, const std::vector<Box3D>& b);
Eigen::MatrixXd iou_2d_matrix(const std::vector<Box2D>& a, const std::vector<Box2D>& b);

}  // namespace voxeld
