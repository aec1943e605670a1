#include "format/detections_json.h"

#include "detector/results.h"

namespace voxeld::format {

using nlohmann::json;

json detections_json(const std::vector<Detection>& detections, long num_points, const StageTimes& t,
                     const Calibration* calib, std::optional<ImageSize> image, FieldOfView fov) {
  json list = json::array();
  int in_view = 0;
  for (const Detection& d : detections) {
    json j = {{"label", d.label}, {"score", d.score}, {"box", d.box.as_array()}};
    if (calib != nullptr) {
      const CameraBox cam = lidar_to_camera_box(d.box, *calib);
      const auto box2d = cam.z > 0.1
                             ? project_to_image_box(camera_box_corners(cam), *calib, image.value_or(kKittiImageSize))
                             : std::nullopt;
      if (fov == FieldOfView::Full) j["in_camera_view"] = box2d.has_value();
      if (fov == FieldOfView::Front || box2d) {
        j["camera_box"] = {cam.h, cam.w, cam.l, cam.x, cam.y, cam.z, cam.ry};
        j["alpha"] = observation_alpha(cam);
        j["bbox"] = box2d ? json{box2d->x1, box2d->y1, box2d->x2, box2d->y2} : json(nullptr);
      }
      in_view += box2d ? 1 : 0;
    }
    list.push_back(j);
  }
  json result = {{"detections", list},
                 {"fov", field_of_view_name(fov)},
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
  if (calib != nullptr && fov == FieldOfView::Full) {
    result["camera_view_note"] =
        "fov=full with a calibration: boxes all around the sensor (LiDAR frame); camera_box, "
        "alpha and bbox only for the " +
        std::to_string(in_view) + " of " + std::to_string(detections.size()) +
        " boxes in the camera's view (in_camera_view)";
  }
  return result;
}

}  // namespace voxeld::format
