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

// Self-training labels from detections (ST3D's partition): a detection scoring at least `positive` becomes a label
// of its class; one scoring in [ignore, positive) a DontCare region with its 3D box, which training treats as an
// ignored region (neither positive nor negative); lower ones nothing. Throws unless 0 <= ignore <= positive <= 1.
std::vector<KittiObject> pseudo_labels(const std::vector<Detection>& detections, const Calibration& calib,
                                       ImageSize image, double positive, double ignore);

}  // namespace voxeld
