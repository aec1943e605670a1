// JSON of detections, shared by `voxeld detect --json` and the server's /v1/detect:
//   {"detections": [{"label", "score", "box": [x, y, z, dx, dy, dz, heading]  (LiDAR frame)
//                    [, "camera_box": [h, w, l, x, y, z, ry], "bbox": [x1, y1, x2, y2], "alpha"]
//                    [, "in_camera_view"]}],
//    "fov", "num_points", "timings_ms": {"voxelize", "vfe", "backbone_3d", "backbone_2d", "dense_head",
//    "postprocess", "total"} [, "camera_view_note"]}
// With a calibration, fov=front boxes are all in the camera's view (the cloud was cropped to it); fov=full boxes
// lie all around, and only those in view (in front of the camera, projecting into the image) carry camera fields.
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <vector>

#include "detector/surround.h"
#include "kitti/calib.h"
#include "kitti/camera_geometry.h"
#include "net/detector.h"

namespace voxeld::format {

nlohmann::json detections_json(const std::vector<Detection>& detections, long num_points, const StageTimes& times,
                               const Calibration* calib = nullptr, std::optional<ImageSize> image = std::nullopt,
                               FieldOfView fov = FieldOfView::Front);

}  // namespace voxeld::format
