// Anchors, their assignment to ground truth, VoxelNet's residual box encoding, and rotated NMS. No LibTorch here:
// the network TU consumes these plain arrays.
#pragma once

#include <vector>

#include "detector/config.h"
#include "geometry/box3d.h"

namespace voxeld {

// All anchors of a config, location-major: index = (iy * W' + ix) * A + a, with A = classes x rotations and
// a = class * rotations + rotation.
struct AnchorSet {
  int height = 0, width = 0, per_location = 0;  // H', W', A
  std::vector<Box3D> boxes;                     // (H' * W' * A,)
  std::vector<int> class_of;                    // (N,) index into config.classes
};
AnchorSet make_anchors(const DetectorConfig& config);

struct GroundTruth {
  Box3D box;
  int class_index = -1;  // index into config.classes; -1: a box to ignore (Van for Car, Person_sitting, ...)
};

struct AnchorTargets {
  std::vector<int8_t> labels;     // (N,) 1 positive, 0 negative, -1 ignored
  std::vector<float> regression;  // (N, 7) residuals for positives, zero elsewhere
  std::vector<int8_t> direction;  // (N,) direction bin of the matched box for positives, -1 elsewhere
  int num_positive = 0, num_negative = 0;
};

// Positive at BEV IoU >= matched, negative below unmatched, plus the best anchor of each ground truth; anchors
// overlapping an ignored box by >= unmatched are ignored rather than negative.
AnchorTargets assign_targets(const DetectorConfig& config, const AnchorSet& anchors,
                             const std::vector<GroundTruth>& gt);

// VoxelNet's encoding: (dx, dy) / diagonal, dz / height, log size ratios, heading difference (wrapped to a period
// of pi when a direction classifier resolves the rest, to 2 pi otherwise).
std::array<float, 7> encode_box(const Box3D& gt, const Box3D& anchor, bool direction_classifier);
Box3D decode_box(const std::array<float, 7>& delta, const Box3D& anchor);

// Direction bin (2 bins) of a heading, offset by pi/4 so the bin edge is not at the common 0 / pi headings.
int direction_bin(double heading);
// The heading with its pi ambiguity resolved by a direction bin.
double resolve_heading(double heading, int bin);

struct ScoredBox {
  Box3D box;
  float score = 0;
  int class_index = 0;
};

// Greedy rotated NMS per class on BEV IoU; keeps at most max_keep, highest score first.
std::vector<ScoredBox> rotated_nms(std::vector<ScoredBox> boxes, double iou_threshold, int max_keep);

}  // namespace voxeld
