// Pictures of a frame, like the seed's Fig. 8-11: a bird's-eye view of the cloud with boxes and a metric grid,
// and the camera image with the 3D boxes projected as wireframes. OpenCV draws and encodes; its headers stay in
// render.cpp.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "geometry/box3d.h"
#include "io/point_cloud.h"
#include "kitti/calib.h"

namespace voxeld {

enum class BoxStyle { GroundTruth, Prediction, DontCare };

struct DrawBox {
  Box3D box;                    // LiDAR frame
  std::string label;            // class name, drawn beside the box
  std::optional<double> score;  // drawn for predictions
  BoxStyle style = BoxStyle::GroundTruth;
};

enum class PointColor { Height, Reflectance };

struct BevOptions {
  // The area shown, LiDAR frame, metres; the KITTI car range by default.
  double x_min = 0.0, x_max = 70.4, y_min = -40.0, y_max = 40.0;
  double metres_per_pixel = 0.1;
  double grid_step = 10.0;  // metres between grid lines
  PointColor color = PointColor::Height;
  void validate() const;
};

// A square view centred on the sensor reaching `radius` metres every way, rounded up to the grid step (fov=full).
BevOptions bev_all_around(double radius);

// PNG bytes of the bird's-eye view: x (forward) points up, y (left) to the left.
std::vector<unsigned char> render_bev_png(const PointCloud& cloud, const std::vector<DrawBox>& boxes,
                                          const BevOptions& options);

// PNG bytes of the camera view: the image at image_path with the cloud's points coloured by depth (if given)
// and the boxes' wireframes (front face marked).
std::vector<unsigned char> render_camera_png(const std::string& image_path, const PointCloud* cloud,
                                             const std::vector<DrawBox>& boxes, const Calibration& calib);

void write_png(const std::string& path, const std::vector<unsigned char>& png);

}  // namespace voxeld
