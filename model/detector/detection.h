// One detected object, what every consumer of the detector shares (results formatting, evaluation, the server),
// at the detector layer so that none of them needs the networks (net/) to name it.
#pragma once

#include <string>

#include "detector/config.h"
#include "detector/targets.h"
#include "geometry/box3d.h"

namespace voxeld {

struct Detection {
  Box3D box;  // LiDAR frame
  int class_index = 0;
  std::string label;  // KITTI class name
  float score = 0;
};

// A post-processing box as a detection (the config names its class), and back.
inline Detection detection_of(const ScoredBox& b, const DetectorConfig& c) {
  return {b.box, b.class_index, c.classes[static_cast<size_t>(b.class_index)].name, b.score};
}
inline ScoredBox scored_box_of(const Detection& d) {
  return {d.box, d.score, d.class_index};
}

}  // namespace voxeld
