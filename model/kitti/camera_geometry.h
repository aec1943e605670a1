// Conversions between voxeld's LiDAR-frame Box3D and KITTI's camera-frame labels, and the camera projections
// that the KITTI devkit relies on (2D boxes, alpha, the field-of-view crop).
#pragma once

#include <optional>

#include "geometry/box3d.h"
#include "io/image_header.h"  // ImageSize
#include "io/point_cloud.h"
#include "kitti/calib.h"
#include "kitti/label.h"

namespace voxeld {

// The left colour camera's image size in KITTI's recordings (and SynthKITTI's): used only for a frame that ships
// no image, whose real size cannot be read from its PNG header.
constexpr ImageSize kKittiImageSize{1242, 375};

// Camera label -> LiDAR box: the bottom centre lifted by h/2 and mapped through rect_to_lidar;
// (dx, dy, dz) = (l, w, h); heading = -ry - pi/2 (camera yaw about +y down, LiDAR yaw about +z up).
Box3D camera_to_lidar_box(const CameraBox& box, const Calibration& calib);
CameraBox lidar_to_camera_box(const Box3D& box, const Calibration& calib);

// (8, 3) corners in the rectified camera frame, the devkit's order (bottom face y = 0 first, then the top).
Corners3D camera_box_corners(const CameraBox& box);

// The 12 edges of a box's corners (camera frame), each clipped to the part in front of the near plane
// (z >= 0.1 m); edges wholly behind it are dropped. `edge` indexes the devkit's corner order: 0-3 the bottom face,
// 4-7 the top, 8-11 the verticals; edges 0, 4, 8 and 9 bound the front face.
struct ClippedEdge {
  Eigen::Vector3d a, b;
  int edge;
};
std::vector<ClippedEdge> clip_edges_to_near_plane(const Corners3D& corners_rect);

// The image-plane box of 3D corners in the rectified camera frame: the box's edges are clipped to the
// near plane (z >= 0.1 m) before projection, the result clipped to [0, W-1] x [0, H-1]. Empty when nothing of the
// box is in front of the camera or inside the image.
std::optional<Box2D> project_to_image_box(const Corners3D& corners_rect, const Calibration& calib, ImageSize image);

// Points inside a label's box, decided in the rectified camera frame exactly as the label defines the box
// (|local x| <= l/2, |local z| <= w/2, y - h <= Y <= y about the bottom centre). A LiDAR-frame Box3D drops the
// calibration's small tilt between camera y and LiDAR z, so it can differ from this by points near the faces.
int count_points_in_camera_box(const CameraBox& box, const PointCloud& cloud, const Calibration& calib);

// Observation angle of a camera box: ry - atan2(x, z), wrapped to [-pi, pi).
double observation_alpha(const CameraBox& box);

// Indices (M,) of the points that project into the left colour image with rectified depth in (0.001, 100) m:
// the points KITTI's velodyne_reduced keeps.
std::vector<int> field_of_view_indices(const PointCloud& cloud, const Calibration& calib, ImageSize image);
PointCloud crop_to_field_of_view(const PointCloud& cloud, const Calibration& calib, ImageSize image);

}  // namespace voxeld
