// Detections as KITTI result lines: the LiDAR box converted to the camera label, its 2D box in the image
// (projection clipped to the image) and alpha, so result files score under the devkit.
#pragma once

#include <vector>

#include "kitti/camera_geometry.h"
#include "kitti/label.h"
#include "net/detector.h"

namespace voxeld {

// Detections whose box projects nowhere into the image are left out (KITTI evaluates the camera's view only).
std::vector<KittiObject> detections_to_kitti(const std::vector<Detection>& detections, const Calibration& calib,
                                             ImageSize image);

}  // namespace voxeld
