// Detections as KITTI result lines: the LiDAR box converted to the camera label, its 2D box in the image
// (projection clipped to the image) and alpha, so result files score under the devkit.
#pragma once

#include <Eigen/Geometry>
#include <vector>

#include "detector/detection.h"
#include "kitti/camera_geometry.h"
#include "kitti/label.h"

namespace voxeld {

// Detections whose box projects nowhere into the image are left out (KITTI evaluates the camera's view only).
std::vector<KittiObject> detections_to_kitti(const std::vector<Detection>& detections, const Calibration& calib,
                                             ImageSize image);

// Self-training labels from detections (ST3D's partition): a detection scoring at least `positive` becomes a label
// of its class; one scoring in [ignore, positive) a DontCare region with its 3D box, which training treats as an
// ignored region (neither positive nor negative); lower ones nothing. Throws unless 0 <= ignore <= positive <= 1.
std::vector<KittiObject> pseudo_labels(const std::vector<Detection>& detections, const Calibration& calib,
                                       ImageSize image, double positive, double ignore);

// Temporally consistent self-training labels over a sequence of scans: per_scan[i] holds scan i's detections and
// poses[i] its pose in the sequence's frame (geometry/registration.h: sequence_poses). A detection scoring at least
// `positive` stays a label only where every neighbouring scan within `window` scans (of those that exist) has a
// detection of its class scoring at least `ignore` whose centre, moved into scan i's frame by the ego-motion, lies
// within `match_distance` metres in bird's eye view. A confident detection that flickers becomes an ignored region
// (dropped where ignore == positive leaves no ignored band); the rest as pseudo_labels. `flickering` counts those.
struct TemporalCheck {
  int window = 1;
  double match_distance = 2.0;  // metres: a car at 70 km/h moves 1.9 m in the 0.1 s between KITTI scans
};
std::vector<std::vector<KittiObject>> temporal_pseudo_labels(const std::vector<std::vector<Detection>>& per_scan,
                                                             const std::vector<Eigen::Isometry3d>& poses,
                                                             const Calibration& calib, ImageSize image, double positive,
                                                             double ignore, const TemporalCheck& check,
                                                             int* flickering = nullptr);

// Hard negatives for training (voxeld mine-negatives): the detections scoring at least `min_score` whose box centre
// lies farther than `clearance` metres in bird's eye view from every labelled object of the frame, of any type, and
// whose 2D box centre lies in no DontCare region (which may hide an unlabelled object). Real background that the
// detector reads as an object, as KITTI result lines: what it claimed, with the score. Throws unless min_score is in
// [0, 1] and clearance >= 0.
std::vector<KittiObject> false_positives(const std::vector<Detection>& detections,
                                         const std::vector<KittiObject>& labels, const Calibration& calib,
                                         ImageSize image, double min_score, double clearance);

}  // namespace voxeld
