#include "detector/results.h"

namespace voxeld {

std::vector<KittiObject> detections_to_kitti(const std::vector<Detection>& detections, const Calibration& calib,
                                             ImageSize image) {
  std::vector<KittiObject> out;
  for (const Detection& d : detections) {
    KittiObject o;
    o.type = d.label;
    o.truncated = -1;
    o.occluded = -1;
    o.box = lidar_to_camera_box(d.box, calib);
    if (o.box.z <= 0.1) continue;
    const auto box2d = project_to_image_box(camera_box_corners(o.box), calib, image);
    if (!box2d) continue;
    o.bbox = *box2d;
    o.alpha = observation_alpha(o.box);
    o.score = d.score;
    out.push_back(o);
  }
  return out;
}

}  // namespace voxeld
