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

// Hard negatives for training (voxeld mine-negatives): the detections scoring at least `min_score` whose box centre
// lies farther than `clearance` metres in bird's eye view from every labelled object of the frame, of any type, and
// whose 2D box centre lies in no DontCare region (which may hide an unlabelled object). Real background that the
// detector reads as an object, as KITTI result lines: what it claimed, with the score. Throws unless min_score is in
// [0, 1] and clearance >= 0.
std::vector<KittiObject> false_positives(const std::vector<Detection>& detections,
                                         const std::vector<KittiObject>& labels, const Calibration& calib,
                                         ImageSize image, double min_score, double clearance);

}  // namespace voxeld
