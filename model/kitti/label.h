// KITTI label_2 / result files: one object a line,
//   type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry [score]
// with (x, y, z) the bottom centre of the box in the rectified camera frame and ry its yaw about camera y.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "geometry/box2d.h"

namespace voxeld {

// A box in the rectified camera frame, as a KITTI label describes it.
struct CameraBox {
  double h = 0, w = 0, l = 0;  // height, width, length (metres)
  double x = 0, y = 0, z = 0;  // bottom centre, rectified camera frame
  double ry = 0;               // yaw about the camera y axis, [-pi, pi]
};

struct KittiObject {
  std::string type;             // Car, Van, Truck, Pedestrian, Person_sitting, Cyclist, Tram, Misc, DontCare
  double truncated = 0;         // 0 (fully in the image) .. 1
  int occluded = 0;             // 0 visible, 1 partly, 2 largely occluded, 3 unknown (-1 in result files)
  double alpha = 0;             // observation angle, [-pi, pi]
  Box2D bbox;                   // in the left colour image
  CameraBox box;                // 3D box, camera frame
  std::optional<double> score;  // the 16th field, in result files

  bool is_dontcare() const { return type == "DontCare"; }
};

// The KITTI object classes; any other type in a file is an error.
const std::vector<std::string>& kitti_class_names();

// What a file must hold: labels have 15 fields (16 tolerated), results always 16 (the score).
enum class LabelFile { Labels, Results };

// Throws naming the file, the line and the field.
std::vector<KittiObject> read_labels(const std::string& path, LabelFile kind = LabelFile::Labels);
std::vector<KittiObject> parse_labels(std::string_view content, const std::string& name,
                                      LabelFile kind = LabelFile::Labels);

// Labels as KITTI ships them (two decimals); results with four decimals and the score.
std::string format_labels(const std::vector<KittiObject>& objects);
std::string format_results(const std::vector<KittiObject>& objects);
void write_labels(const std::string& path, const std::vector<KittiObject>& objects);
void write_results(const std::string& path, const std::vector<KittiObject>& objects);

}  // namespace voxeld
