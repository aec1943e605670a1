#include "format/detections_json.h"

#include "detector/results.h"

namespace voxeld::format {

using nlohmann::json;

json detections_json(const std::vector<Detection>& detections, long num_points, const StageTimes& t,
                     const Calibration* calib, std::optional<ImageSize> image) {
  json list = json::array();
  for (const Detection& d : detections) {
    json j = {{"label", d.label}, {"score", d.score}, {"box", d.box.as_array()}};
    if (calib != nullptr) {
      const CameraBox cam = lidar_to_camera_box(d.box, *calib);
      j["camera_box"] = {cam.h, cam.w, cam.l, cam.x, cam.y, cam.z, cam.ry};
      j["alpha"] = observation_alpha(cam);
      const auto box2d = cam.z > 0.1
                             ? project_to_image_box(camera_box_corners(cam), *calib, image.value_or(kKittiImageSize))
                             : std::nullopt;
      j["bbox"] = box2d ? json{box2d->x1, box2d->y1, box2d->x2, box2d->y2} : json(nullptr);
    }
    list.push_back(j);
  }
  return {{"detections", list},
          {"num_points", num_points},
          {"timings_ms",
           {{"voxelize", t.voxelize},
            {"vfe", t.vfe},
            {"backbone_3d", t.backbone_3d},
            {"backbone_2d", t.backbone_2d},
            {"dense_head", t.dense_head},
            {"roi_head", t.roi_head},
            {"postprocess", t.postprocess},
            {"total", t.total()}}}};
}

}  // namespace voxeld::format
