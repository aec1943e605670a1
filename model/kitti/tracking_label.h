// KITTI tracking label_02 / result files: one object of one frame a line,
//   frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry [score]
// (labels: 17 fields, truncation a level 0/1/2 and DontCare regions with track id -1; results: 17 or 18), and the
// devkit's seqmap, "SSSS empty FIRST LAST" a line.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "kitti/label.h"

namespace voxeld {

struct TrackedObject {
  int frame = 0;
  int track_id = -1;   // -1: DontCare (or no track)
  KittiObject object;  // type, truncation, occlusion, alpha, 2D box, 3D box (camera frame), score
};

// Read back as the tools read them by eval/tracking_eval.h (read_tracking_boxes).
// Results as trackers write them: four decimals, the score when there is one.
std::string format_tracking_results(const std::vector<TrackedObject>& objects);
void write_tracking_results(const std::string& path, const std::vector<TrackedObject>& objects);

struct SeqmapEntry {
  std::string sequence;     // "0013"
  int first = 0, last = 0;  // the devkit scores last - first + 1 frames, TrackEval `last` frames
};
std::vector<SeqmapEntry> read_seqmap(const std::string& path);

}  // namespace voxeld
