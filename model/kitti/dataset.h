// A KITTI object tree on disk:
//   ROOT/{training,testing}/{velodyne/NNNNNN.bin, label_2/NNNNNN.txt, calib/NNNNNN.txt, image_2/NNNNNN.png}
//   ROOT/ImageSets/{train,val,test,...}.txt
// SynthKITTI writes the same layout, so everything downstream reads both alike.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "io/point_cloud.h"
#include "kitti/calib.h"
#include "kitti/camera_geometry.h"
#include "kitti/label.h"

namespace voxeld {

// "ROOT:SPLIT" or "ROOT" (then default_split) -> {root, split}. A colon followed by a path separator belongs to the
// root.
struct RootSpec {
  std::string root, split;
};
RootSpec parse_root_spec(const std::string& spec, const std::string& default_split);

// Width and height from a PNG's IHDR chunk, without decoding the image. Throws naming the file.
ImageSize read_png_size(const std::string& path);

// One frame id a line (KITTI's 6-digit ids); blank lines skipped. Throws naming the file and line.
std::vector<std::string> read_image_set(const std::string& path);

struct KittiFramePaths {
  std::string id;
  std::string velodyne;  // always present
  std::string calib;     // empty when absent
  std::string label;     // empty when absent (testing split)
  std::string image;     // empty when absent
};

// Everything of one frame, loaded.
struct KittiFrame {
  std::string id;
  PointCloud points;  // (N, 4)
  std::optional<Calibration> calib;
  std::vector<KittiObject> labels;      // empty when the frame has no label file
  std::optional<ImageSize> image_size;  // from the PNG header when image_2 has the frame
};

class KittiIndex {
 public:
  // Scans ROOT/training and ROOT/testing (either may be absent, not both). Throws NotFound naming ROOT.
  static KittiIndex open(const std::string& root);

  const std::string& root() const { return root_; }
  // "training" or "testing"
  std::vector<std::string> frame_ids(const std::string& split = "training") const;
  KittiFramePaths paths(const std::string& id, const std::string& split = "training") const;
  KittiFrame load(const std::string& id, const std::string& split = "training") const;
  // ROOT/ImageSets/NAME.txt
  std::vector<std::string> image_set(const std::string& name) const;
  // The frames of a named split (its ImageSets file must exist: NotFound naming it), or every training frame when
  // `name` is empty.
  std::vector<std::string> split_frames(const std::string& name) const;

 private:
  std::string root_;
  std::vector<std::string> training_ids_, testing_ids_;
};

}  // namespace voxeld
