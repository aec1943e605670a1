// Training targets of the second stage (Voxel R-CNN's proposal target layer): RoIs sampled from a frame's
// proposals (and its ground-truth boxes, so every object has a well-placed RoI), with the IoU-guided confidence
// target and the box residuals in each RoI's own frame. Torch-free; the network turns these into tensors.
#pragma once

#include <array>
#include <vector>

#include "geometry/box3d.h"
#include "sim/rng.h"

namespace voxeld {

struct RoiSampling {
  int rois_per_frame = 128;
  double fg_fraction = 0.5;       // at most this share of the sample is foreground
  double reg_fg_iou = 0.55;       // foreground (and regressed) at 3D IoU >= this
  double cls_fg_iou = 0.75;       // confidence target 1 at or above
  double cls_bg_iou = 0.25;       // confidence target 0 at or below; linear between
  double hard_bg_iou = 0.1;       // background in [hard_bg_iou, reg_fg_iou) is "hard"
  double hard_bg_fraction = 0.8;  // share of the background drawn from the hard ones
};

struct RoiTarget {
  Box3D roi;                        // the sampled RoI (a proposal or a ground-truth box)
  int gt = -1;                      // the ground-truth box it overlaps most; -1 without ground truth
  double iou = 0;                   // 3D IoU with that box
  double confidence = 0;            // IoU-guided target in [0, 1]
  bool regress = false;             // foreground: has a residual target
  std::array<float, 7> residual{};  // encode_roi_residual(roi, gt box) where regress
};

// The IoU-guided confidence target: 0 at or below bg, 1 at or above fg, linear between.
double iou_guided_confidence(double iou, double bg, double fg);

// The ground-truth box relative to the RoI in the RoI's canonical frame (centre at the origin, heading 0): centre
// offset rotated by -heading and scaled by the RoI's BEV diagonal (x, y) and height (z), log size ratios, and the
// heading difference. decode_roi_residual inverts it exactly.
std::array<float, 7> encode_roi_residual(const Box3D& roi, const Box3D& gt);
Box3D decode_roi_residual(const Box3D& roi, const std::array<float, 7>& residual);

// Up to rois_per_frame RoIs from proposals + ground truth: the foreground (IoU >= reg_fg_iou) up to its share, the
// rest background with hard_bg_fraction of it from the hard band; fewer when the frame has fewer candidates.
// A candidate short of foreground that overlaps an ignored box (3D IoU >= hard_bg_iou) is never drawn: an uncertain
// object is neither a target nor background.
std::vector<RoiTarget> sample_roi_targets(const std::vector<Box3D>& proposals, const std::vector<Box3D>& gt,
                                          const RoiSampling& sampling, sim::Rng& rng,
                                          const std::vector<Box3D>& ignored = {});

// The targets of given RoIs, none drawn (a cascade's later stage trains on every box the stage before refined):
// each with its best ground-truth box, IoU-guided confidence and, at IoU >= reg_fg_iou, its residual; a RoI short
// of that overlapping an ignored box (3D IoU >= hard_bg_iou) is left out, as sample_roi_targets never draws one.
std::vector<RoiTarget> roi_targets_of(const std::vector<Box3D>& rois, const std::vector<Box3D>& gt,
                                      const RoiSampling& sampling, const std::vector<Box3D>& ignored = {});

}  // namespace voxeld
