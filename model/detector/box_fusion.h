// Test-time augmentation's merge (torch-free): the boxes one model found on a scan and on its mirror image (y -> -y),
// fused so that a box both views find keeps the mean of their boxes and scores, and a box only one view finds keeps
// half its score (the mean with the view that scored it 0): clutter the model reads as a car in one view only
// sinks below the threshold, a car seen in both stays.
#pragma once

#include <vector>

#include "detector/targets.h"
#include "io/point_cloud.h"

namespace voxeld {

// The cloud mirrored about the x-z plane (y -> -y), exactly.
PointCloud mirror_y(const PointCloud& points);
// A box of the mirrored cloud in the original's frame: y -> -y, heading -> -heading.
Box3D mirror_y(const Box3D& box);

// `a` and `b` (both in one frame) matched greedily by score at BEV IoU >= match_iou within a class; a pair becomes
// one box with the score-weighted mean of their centres and sizes and of their headings (b's turned by pi when the
// two point opposite ways), scored (a + b) / 2; an unmatched box keeps score / 2. Sorted by score, highest first.
std::vector<ScoredBox> fuse_two_views(const std::vector<ScoredBox>& a, const std::vector<ScoredBox>& b,
                                      double match_iou);

}  // namespace voxeld
