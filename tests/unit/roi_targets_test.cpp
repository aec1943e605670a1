// Second-stage training targets (model/detector/roi_targets.h): residuals in the RoI's frame invert exactly, the
// IoU-guided confidence is the linear ramp, and the RoI sample has the foreground share, the hard-background share
// and the targets its settings ask for.
#include "detector/roi_targets.h"

#include <gtest/gtest.h>

#include <cmath>
#include <set>

#include "common/error.h"
#include "detector/roi_point_features.h"
#include "geometry/iou.h"
#include "support/box_support.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

Box3D box(double x, double y, double heading, double dx = 3.9, double dy = 1.6, double dz = 1.56) {
  Box3D b;
  b.x = x, b.y = y, b.z = -0.8, b.dx = dx, b.dy = dy, b.dz = dz, b.heading = heading;
  return b;
}

TEST(RoiTargets, ResidualsInTheRoiFrameInvertExactly) {
  sim::Rng rng(3);
  for (int i = 0; i < 200; ++i) {
    const Box3D roi = box(rng.uniform(0, 60), rng.uniform(-30, 30), rng.uniform(-3.2, 3.2), rng.uniform(1, 5),
                          rng.uniform(0.5, 2.5), rng.uniform(0.5, 3));
    Box3D gt = roi;
    gt.x += rng.uniform(-1, 1), gt.y += rng.uniform(-1, 1), gt.z += rng.uniform(-0.3, 0.3);
    gt.dx *= rng.uniform(0.8, 1.2), gt.dy *= rng.uniform(0.8, 1.2), gt.dz *= rng.uniform(0.8, 1.2);
    gt.heading += rng.uniform(-0.5, 0.5);
    testing::expect_box_near(decode_roi_residual(roi, encode_roi_residual(roi, gt)), gt, 1e-4);
  }
  // In the RoI's frame: a box ahead of a RoI heading +y has a positive first residual and no lateral one.
  const auto r = encode_roi_residual(box(10, 5, M_PI / 2), box(10, 6, M_PI / 2));
  EXPECT_NEAR(r[0], 1.0 / std::hypot(3.9, 1.6), 1e-6);
  EXPECT_NEAR(r[1], 0.0, 1e-6);
  for (int k = 2; k < 7; ++k) EXPECT_NEAR(r[static_cast<size_t>(k)], 0.0, 1e-6);
  // A ground-truth box facing the other way is the same box turned by pi: the heading residual stays within
  // [-pi/2, pi/2], and the decoded box keeps the RoI's direction.
  const Box3D roi = box(20, 3, 0.2), flipped = box(20.5, 3, 0.3 + M_PI);
  const auto f = encode_roi_residual(roi, flipped);
  EXPECT_NEAR(f[6], 0.1, 1e-6);
  const Box3D back = decode_roi_residual(roi, f);
  EXPECT_NEAR(back.heading, 0.3, 1e-6);
  EXPECT_NEAR(back.x, 20.5, 1e-5);
}

TEST(RoiTargets, ConfidenceIsTheIouRampBetweenTheThresholds) {
  EXPECT_DOUBLE_EQ(iou_guided_confidence(0.1, 0.25, 0.75), 0.0);
  EXPECT_DOUBLE_EQ(iou_guided_confidence(0.25, 0.25, 0.75), 0.0);
  EXPECT_DOUBLE_EQ(iou_guided_confidence(0.5, 0.25, 0.75), 0.5);
  EXPECT_DOUBLE_EQ(iou_guided_confidence(0.75, 0.25, 0.75), 1.0);
  EXPECT_DOUBLE_EQ(iou_guided_confidence(0.9, 0.25, 0.75), 1.0);
}

// A cascade's later stage: every given RoI gets its target, none drawn, at that stage's own threshold; a RoI on an
// ignored box is left out unless it is foreground.
// Point-level geometry of a RoI (issue 46): each grid cell's log(1 + count) and its points' mean offset from the
// cell's centre in cell sizes, in the RoI's own frame; other frames' points and points outside count for nothing.
TEST(RoiPointFeatures, EachCellHoldsItsPointsCountAndMeanOffset) {
  const int grid = 2;                                // cells 2 x 0.8 x 0.78 m of a 4 x 1.6 x 1.56 box
  Box3D roi = box(10, 0, M_PI / 2, 4.0, 1.6, 1.56);  // turned: its x axis is the LiDAR frame's y
  // (frame, x, y, z): two points in the cell at the RoI's (+x, +y, +z) corner, one in its (-x, -y, -z) one, one in
  // another frame there, one outside the box.
  const std::vector<float> points = {
      0, 9.7f,  1.5f,  -0.3f,  // local (1.5, 0.3, 0.5): cell (1, 1, 1), centre (1.0, 0.4, 0.39)
      0, 9.7f,  0.5f,  -0.3f,  // local (0.5, 0.3, 0.5): cell (1, 1, 1)
      0, 10.2f, -1.0f, -1.3f,  // local (-1.0, -0.2, -0.5): cell (0, 0, 0), centre (-1.0, -0.4, -0.39)
      1, 9.7f,  1.5f,  -0.3f,  // another frame
      0, 12.0f, 0.0f,  -0.8f,  // local (0, -2, 0): outside
  };
  const std::vector<float> f = roi_point_features(points.data(), 5, {roi}, {0}, grid);
  ASSERT_EQ(f.size(), static_cast<size_t>(8 * kRoiPointFeatures));
  const auto cell = [&](int ix, int iy, int iz) { return &f[static_cast<size_t>(((ix * grid + iy) * grid + iz) * 4)]; };
  const float* far_corner = cell(1, 1, 1);
  EXPECT_NEAR(far_corner[0], std::log1p(2.0), 1e-6);
  EXPECT_NEAR(far_corner[1], ((1.5 - 1.0) + (0.5 - 1.0)) / 2 / 2.0, 1e-5);  // mean offset 0 along x
  EXPECT_NEAR(far_corner[2], (0.3 - 0.4) / 0.8, 1e-5);
  EXPECT_NEAR(far_corner[3], (0.5 - 0.39) / 0.78, 1e-5);
  const float* near_corner = cell(0, 0, 0);
  EXPECT_NEAR(near_corner[0], std::log1p(1.0), 1e-6);
  EXPECT_NEAR(near_corner[1], 0.0, 1e-5);
  EXPECT_NEAR(near_corner[2], (-0.2 + 0.4) / 0.8, 1e-5);
  EXPECT_NEAR(near_corner[3], (-0.5 + 0.39) / 0.78, 1e-5);
  float others = 0;
  for (int ix = 0; ix < 2; ++ix)
    for (int iy = 0; iy < 2; ++iy)
      for (int iz = 0; iz < 2; ++iz)
        if ((ix + iy + iz) % 3 != 0)
          for (int k = 0; k < 4; ++k) others += std::abs(cell(ix, iy, iz)[k]);
  EXPECT_EQ(others, 0.0f);  // the empty cells are zeros
  // The same RoI in frame 1 sees only that frame's point; no RoIs, no features; a bad grid is refused.
  EXPECT_NEAR(roi_point_features(points.data(), 5, {roi}, {1}, grid)[static_cast<size_t>(7 * 4)], std::log1p(1.0),
              1e-6);
  EXPECT_TRUE(roi_point_features(points.data(), 5, {}, {}, grid).empty());
  EXPECT_THROW(roi_point_features(points.data(), 5, {roi}, {0}, 0), Error);
}

TEST(RoiTargets, ACascadeStageTargetsEveryRoiAtItsOwnThreshold) {
  const std::vector<Box3D> gt = {box(10, 0, 0.1)}, ignored = {box(30, 4, 0)};
  Box3D close = gt[0], off = gt[0];
  close.x += 0.15;  // 3D IoU 0.93
  off.x += 0.9;     // 3D IoU in (0.55, 0.65): foreground at 0.55, not at 0.65
  const std::vector<Box3D> rois = {close, off, box(40, -5, 0), ignored[0]};
  RoiSampling p;
  p.reg_fg_iou = 0.65;
  const auto targets = roi_targets_of(rois, gt, p, ignored);
  ASSERT_EQ(targets.size(), 3u);  // the RoI on the ignored box is left out
  EXPECT_TRUE(targets[0].regress);
  EXPECT_NEAR(targets[0].iou, iou_3d(close, gt[0]), 1e-12);
  EXPECT_NEAR(decode_roi_residual(close, targets[0].residual).x, gt[0].x, 1e-4);
  EXPECT_GT(targets[1].iou, 0.55);
  EXPECT_LT(targets[1].iou, 0.65);
  EXPECT_FALSE(targets[1].regress);
  EXPECT_DOUBLE_EQ(targets[1].confidence, iou_guided_confidence(targets[1].iou, 0.25, 0.75));
  EXPECT_EQ(targets[2].iou, 0.0);
  EXPECT_EQ(targets[2].confidence, 0.0);
  p.reg_fg_iou = 0.55;
  EXPECT_TRUE(roi_targets_of(rois, gt, p, ignored)[1].regress);
  EXPECT_TRUE(roi_targets_of({}, gt, p).empty());
  EXPECT_EQ(roi_targets_of(rois, {}, p).size(), 4u);  // no ground truth: all background
}

TEST(RoiTargets, TheSampleHasItsForegroundAndHardBackgroundShares) {
  const std::vector<Box3D> gt = {box(10, 0, 0.1), box(25, 5, 1.2)};
  sim::Rng rng(7);
  std::vector<Box3D> proposals;
  for (int i = 0; i < 300; ++i) {  // jittered copies of both cars: from near misses to good fits
    Box3D b = gt[static_cast<size_t>(i % 2)];
    const double s = (i % 3 + 1) * 0.35;
    b.x += rng.uniform(-s, s), b.y += rng.uniform(-s, s), b.heading += rng.uniform(-0.3, 0.3);
    proposals.push_back(b);
  }
  for (int i = 0; i < 300; ++i) proposals.push_back(box(rng.uniform(30, 60), rng.uniform(-20, 20), 0));  // far off
  RoiSampling p;
  const auto sample = sample_roi_targets(proposals, gt, p, rng);
  ASSERT_EQ(sample.size(), 128u);
  size_t fg = 0, hard = 0;
  for (const RoiTarget& t : sample) {
    ASSERT_GE(t.gt, 0);
    EXPECT_NEAR(t.iou, iou_3d(t.roi, gt[static_cast<size_t>(t.gt)]), 1e-9);
    EXPECT_DOUBLE_EQ(t.confidence, iou_guided_confidence(t.iou, 0.25, 0.75));
    EXPECT_EQ(t.regress, t.iou >= 0.55);
    if (t.regress) {
      ++fg;
      const Box3D back = decode_roi_residual(t.roi, t.residual);
      EXPECT_NEAR(back.x, gt[static_cast<size_t>(t.gt)].x, 1e-4);
    } else if (t.iou >= 0.1) {
      ++hard;
    }
  }
  EXPECT_EQ(fg, 64u);  // half, as there are more than 64 foreground candidates
  EXPECT_EQ(hard, static_cast<size_t>(std::round(0.8 * 64)));
  // Without ground truth: background only, nothing regressed.
  const auto empty = sample_roi_targets(proposals, {}, p, rng);
  ASSERT_EQ(empty.size(), 128u);
  for (const RoiTarget& t : empty) {
    EXPECT_EQ(t.gt, -1);
    EXPECT_FALSE(t.regress);
    EXPECT_EQ(t.confidence, 0.0);
  }
  // Fewer candidates than asked: all of them, each once; the ground-truth boxes themselves are among them.
  const auto few = sample_roi_targets({box(40, 0, 0)}, gt, p, rng);
  EXPECT_EQ(few.size(), 3u);
  size_t perfect = 0;
  for (const RoiTarget& t : few) perfect += t.iou > 0.999;
  EXPECT_EQ(perfect, 2u);
  RoiSampling bad = p;
  bad.cls_bg_iou = 0.9;
  EXPECT_THROW(sample_roi_targets(proposals, gt, bad, rng), Error);
}

}  // namespace
}  // namespace voxeld
