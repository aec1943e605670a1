// The detector's torch-free parts: config, voxelizer, anchors and targets, box encoding, NMS, augmentation.
#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <set>

#include "common/error.h"
#include "detector/config.h"
#include "detector/sample.h"
#include "detector/targets.h"
#include "detector/voxelizer.h"
#include "geometry/iou.h"
#include "sim/rng.h"
#include "support/box_support.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

DetectorConfig small_config() {
  DetectorConfig c = load_config("cpu_default");
  return c;
}

TEST(Config, BuiltinsParseAndRoundTrip) {
  for (const std::string& name : builtin_config_names()) {
    const DetectorConfig c = load_config(name);
    EXPECT_EQ(c.name, name);
    const DetectorConfig again = parse_config(format_config(c), "formatted");
    EXPECT_EQ(format_config(again), format_config(c));
  }
  const DetectorConfig paper = load_config("kitti_voxelnet");
  EXPECT_EQ(paper.grid(), (std::array<int, 3>{352, 400, 10}));  // VoxelNet's 10 x 400 x 352
  EXPECT_EQ(paper.feature_map(), (std::array<int, 2>{200, 176}));
  EXPECT_EQ(paper.max_points_per_voxel, 35);
  EXPECT_DOUBLE_EQ(paper.weight_positive, 1.5);
  // Voxel R-CNN's reference: 0.05 m voxels, the sparse backbone at stride 8 in x-y, the head at 200 x 176.
  const DetectorConfig rcnn = load_config("kitti_voxel_rcnn");
  EXPECT_EQ(rcnn.grid(), (std::array<int, 3>{1408, 1600, 40}));
  EXPECT_EQ(rcnn.bev_stride(), 8);
  EXPECT_EQ(rcnn.feature_map(), (std::array<int, 2>{200, 176}));
  EXPECT_TRUE(rcnn.roi_head);
  EXPECT_EQ(rcnn.proposals_train.pre, 9000);
  EXPECT_EQ(rcnn.proposals_test.post, 100);
  const DetectorConfig seed = load_config("kitti_voxelnet_roi");
  EXPECT_EQ(seed.max_points_per_voxel, 40);  // the seed's T
  EXPECT_EQ(seed.middle, MiddleKind::Conv3d);
  EXPECT_EQ(seed.roi_grid, 6);
  EXPECT_TRUE(seed.roi_head);
  EXPECT_EQ(seed.roi_query_ranges, (std::vector<int>{2, 3, 4}));
  EXPECT_DOUBLE_EQ(seed.weight_roi_corner, 1.0);
  // Everything else as the paper's VoxelNet.
  DetectorConfig as_paper = seed;
  as_paper.name = paper.name, as_paper.max_points_per_voxel = paper.max_points_per_voxel;
  as_paper.roi_head = false, as_paper.roi_query_ranges = paper.roi_query_ranges;
  as_paper.weight_roi_corner = paper.weight_roi_corner;
  EXPECT_EQ(format_config(as_paper), format_config(paper));
  // A checkpoint's config written before the second stage existed reads as one stage.
  std::string old_text = format_config(paper);
  for (const char* key : {"roi_", "proposals_", "middle_strides", "middle_subm", "middle_out"}) {
    for (size_t at; (at = old_text.find(std::string("\n") + key)) != std::string::npos;)
      old_text.erase(at + 1, old_text.find('\n', at + 1) - at);
  }
  EXPECT_EQ(old_text.find("roi_head"), std::string::npos);
  EXPECT_FALSE(parse_config(old_text, "old").roi_head);
}

TEST(Config, SecondStageSettingsAreChecked) {
  const std::string base = format_config(load_config("cpu_default_roi"));
  auto with = [&](const std::string& key, const std::string& value) {
    std::string text = base;
    const size_t at = text.find("\n" + key + " = ") + 1;
    text.replace(at, text.find('\n', at) - at, key + " = " + value);
    return text;
  };
  EXPECT_VOXELD_ERROR(parse_config(with("middle", "none"), "cfg"), "roi_head", "3D feature volumes");
  EXPECT_VOXELD_ERROR(parse_config(with("roi_levels", "1, 4"), "cfg"), "roi_levels", "[1, 3]");
  EXPECT_VOXELD_ERROR(parse_config(with("roi_query_ranges", "2, 2"), "cfg"), "roi_query_ranges", "one range a level");
  EXPECT_VOXELD_ERROR(parse_config(with("proposals_test", "0.7, 100, 2048"), "cfg"), "proposals_test", "pre >= post");
  EXPECT_VOXELD_ERROR(parse_config(with("roi_pool", "sum"), "cfg"), "roi_pool", "'sum' is not one of avg, max");
  EXPECT_VOXELD_ERROR(parse_config(with("middle_strides", "2, 1, 1"), "cfg"), "middle_strides", "start with 1");
  EXPECT_VOXELD_ERROR(parse_config(with("middle_strides", "1, 2"), "cfg"), "middle_strides", "one stride a level");
  EXPECT_VOXELD_ERROR(parse_config(with("roi_confidence_iou", "0.75, 0.25"), "cfg"), "roi_confidence_iou");
  EXPECT_FALSE(parse_config(with("roi_pool", "avg"), "cfg").roi_max_pool);
}

TEST(Config, BadValuesNameTheKey) {
  const std::string base = format_config(load_config("cpu_default"));
  auto with = [&](const std::string& key, const std::string& value) {
    std::string text = base;
    const size_t at = text.find("\n" + key + " = ") + 1;
    text.replace(at, text.find('\n', at) - at, key + " = " + value);
    return text;
  };
  EXPECT_VOXELD_ERROR(parse_config(with("max_points_per_voxel", "0"), "cfg"), "max_points_per_voxel", "[1, 256]");
  EXPECT_VOXELD_ERROR(parse_config(with("voxel_size", "0.3, 0.4, 0.5"), "cfg"), "voxel_size", "divide point_range");
  EXPECT_VOXELD_ERROR(parse_config(with("loss", "hinge"), "cfg"), "field loss", "'hinge' is not one of paper, focal");
  EXPECT_VOXELD_ERROR(parse_config(with("rpn_strides", "2, 2"), "cfg"), "rpn_*");
  EXPECT_VOXELD_ERROR(parse_config(base + "learning_rate = 3\n", "cfg"), "cfg:", "field learning_rate", "unknown key");
  EXPECT_VOXELD_ERROR(parse_config(base + "lr = 0.1\n", "cfg"), "field lr", "set twice");
  EXPECT_VOXELD_ERROR(load_config("/nonexistent/config.cfg"), "neither a built-in");
  // Found by tests/fuzz/config_fuzz.cpp: an integer past int's range was converted regardless (undefined).
  EXPECT_VOXELD_ERROR(parse_config(with("max_voxels_test", "5994355555555555555555555555"), "cfg"),
                      "field max_voxels_test", "out of range");
  EXPECT_VOXELD_ERROR(parse_config(with("rpn_layers", "3, inf, 5"), "cfg"), "field rpn_layers");
}

// Brute force: bin every point, keep the first T in shuffled order by recomputing the same permutation.
TEST(Voxelizer, MatchesABruteForceReference) {
  DetectorConfig c = small_config();
  c.max_points_per_voxel = 4;
  c.max_voxels_test = 100000;
  sim::Rng rng(3);
  PointCloud cloud(5000, 4);
  for (int i = 0; i < cloud.rows(); ++i) {
    // Clustered points so many voxels overflow T; some outside the range.
    cloud.row(i) << static_cast<float>(rng.uniform(-2, 20)), static_cast<float>(rng.uniform(-3, 3)),
        static_cast<float>(rng.uniform(-3.5, 1.5)), static_cast<float>(rng.uniform());
  }
  const Voxelizer voxelizer(c);
  const Voxels v = voxelizer.voxelize(cloud, false, 99);
  std::map<std::array<int, 3>, int> total;  // points of each voxel in the range
  for (int i = 0; i < cloud.rows(); ++i) {
    const int x = static_cast<int>(std::floor((cloud(i, 0) - c.point_range[0]) / c.voxel_size[0]));
    const int y = static_cast<int>(std::floor((cloud(i, 1) - c.point_range[1]) / c.voxel_size[1]));
    const int z = static_cast<int>(std::floor((cloud(i, 2) - c.point_range[2]) / c.voxel_size[2]));
    const auto g = c.grid();
    if (x < 0 || y < 0 || z < 0 || x >= g[0] || y >= g[1] || z >= g[2]) continue;
    ++total[{z, y, x}];
  }
  ASSERT_EQ(v.num_voxels, static_cast<int>(total.size()));
  std::set<std::array<int, 3>> seen;
  for (int i = 0; i < v.num_voxels; ++i) {
    const std::array<int, 3> key = {v.coords[i * 3], v.coords[i * 3 + 1], v.coords[i * 3 + 2]};
    ASSERT_TRUE(total.count(key));
    EXPECT_TRUE(seen.insert(key).second) << "voxel listed twice";
    EXPECT_EQ(v.num_points[static_cast<size_t>(i)], std::min(4, total[key]));
    // Features: each kept point lies in its voxel, offsets average to zero, padding is zero.
    double mean[3] = {0, 0, 0};
    for (int p = 0; p < 4; ++p) {
      const float* f = &v.features[(static_cast<size_t>(i) * 4 + static_cast<size_t>(p)) * 7];
      if (p >= v.num_points[static_cast<size_t>(i)]) {
        for (int k = 0; k < 7; ++k) EXPECT_EQ(f[k], 0.0f);
        continue;
      }
      EXPECT_EQ(static_cast<int>(std::floor((f[0] - c.point_range[0]) / c.voxel_size[0])), key[2]);
      EXPECT_EQ(static_cast<int>(std::floor((f[2] - c.point_range[2]) / c.voxel_size[2])), key[0]);
      for (int a = 0; a < 3; ++a) mean[a] += f[4 + a];
    }
    for (double m : mean) EXPECT_NEAR(m, 0.0, 1e-4);
  }
  // Seeded: the same seed samples the same points; another seed other points.
  EXPECT_EQ(voxelizer.voxelize(cloud, false, 99).features, v.features);
  EXPECT_NE(voxelizer.voxelize(cloud, false, 100).features, v.features);
  // The voxel cap.
  c.max_voxels_test = 100;
  EXPECT_EQ(Voxelizer(c).voxelize(cloud, false, 1).num_voxels, 100);
}

TEST(Targets, EncodeDecodeRoundTrip) {
  const Box3D anchor{20, 3, -1, 3.9, 1.6, 1.56, 0};
  for (const Box3D& gt : {Box3D{20.4, 2.8, -0.8, 4.2, 1.7, 1.5, 0.2}, Box3D{19, 4, -1.2, 3.5, 1.5, 1.7, -2.9}}) {
    for (bool dir : {false, true}) {
      Box3D back = decode_box(encode_box(gt, anchor, dir), anchor);
      if (dir) back.heading = resolve_heading(back.heading, direction_bin(gt.heading));
      back.heading = gt.heading + std::remainder(back.heading - gt.heading, 2 * M_PI);  // compared modulo 2 pi
      testing::expect_box_near(back, gt, 1e-5);
    }
  }
  // VoxelNet's encoding, by hand: dx / diagonal, log ratio.
  const auto d =
      encode_box(Box3D{20 + std::hypot(3.9, 1.6), 3, -1, 3.9 * std::exp(0.5), 1.6, 1.56, 0.3}, anchor, false);
  EXPECT_NEAR(d[0], 1.0, 1e-6);
  EXPECT_NEAR(d[3], 0.5, 1e-6);
  EXPECT_NEAR(d[6], 0.3, 1e-6);
}

TEST(Targets, DirectionBinsSeparateFrontFromBack) {
  EXPECT_NE(direction_bin(0.0), direction_bin(M_PI));
  EXPECT_NE(direction_bin(M_PI / 2), direction_bin(-M_PI / 2));
  for (double h = -3.1; h < 3.1; h += 0.37) {
    EXPECT_NEAR(std::remainder(resolve_heading(h + M_PI, direction_bin(h)) - h, 2 * M_PI), 0.0, 1e-9) << h;
  }
}

TEST(Targets, AnchorMatchingOnHandMadeScenes) {
  DetectorConfig c = small_config();
  const AnchorSet anchors = make_anchors(c);
  ASSERT_EQ(anchors.boxes.size(), static_cast<size_t>(anchors.height * anchors.width * anchors.per_location));
  // A car exactly on an anchor's centre, heading 0: that anchor matches (IoU 1), the 90 degree one at the same
  // place is negative or ignored; far anchors are negative.
  const size_t a0 = (static_cast<size_t>(10) * anchors.width + 20) * 2;
  const Box3D on_anchor = anchors.boxes[a0];
  const AnchorTargets t = assign_targets(c, anchors, {{on_anchor, 0}});
  EXPECT_EQ(t.labels[a0], 1);
  EXPECT_NE(t.labels[a0 + 1], 1);
  EXPECT_EQ(t.labels[0], 0);
  for (int k = 0; k < 7; ++k) EXPECT_NEAR(t.regression[a0 * 7 + static_cast<size_t>(k)], 0.0f, 1e-6);
  // Every positive has IoU >= 0.6 with the car except the forced best anchor.
  int positives = 0;
  for (size_t i = 0; i < anchors.boxes.size(); ++i) {
    if (t.labels[i] != 1) continue;
    ++positives;
    EXPECT_GE(bev_iou(anchors.boxes[i], on_anchor), 0.6 - 1e-9);
  }
  EXPECT_EQ(positives, t.num_positive);
  // A car between anchors with no anchor at 0.6 still gets its best anchor as a positive.
  Box3D between = on_anchor;
  between.x += 0.4, between.y += 0.4, between.heading = 0.5, between.dx = 3.0;
  const AnchorTargets t2 = assign_targets(c, anchors, {{between, 0}});
  EXPECT_GE(t2.num_positive, 1);
  // A Van (ignored box) makes overlapping anchors ignored, not negative.
  const AnchorTargets t3 = assign_targets(c, anchors, {{on_anchor, -1}});
  EXPECT_EQ(t3.num_positive, 0);
  EXPECT_EQ(t3.labels[a0], -1);
}

TEST(Targets, NearestBevMatchingKeepsATurnedCarPositive) {
  // A car turned 40 degrees from the 0 degree anchor it sits on: rotated BEV IoU 0.46 with that anchor and less
  // with the 90 degree one, so only the forced best match is positive and no anchor reaches 0.6. Snapped to the
  // nearer of 0 and 90 degrees, as the field matches, it overlaps the 0 degree anchor fully.
  DetectorConfig c = small_config();
  const AnchorSet anchors = make_anchors(c);
  const size_t a0 = (static_cast<size_t>(10) * anchors.width + 20) * 2;
  Box3D turned = anchors.boxes[a0];
  turned.heading = 40 * M_PI / 180;
  ASSERT_LT(bev_iou(anchors.boxes[a0], turned), 0.6);
  ASSERT_LT(bev_iou(anchors.boxes[a0 + 1], turned), 0.6);
  ASSERT_EQ(c.anchor_match, AnchorMatch::Rotated);  // the default, for the models trained before the option
  const AnchorTargets rotated = assign_targets(c, anchors, {{turned, 0}});
  EXPECT_EQ(rotated.num_positive, 1);  // the forced best match only
  c.anchor_match = AnchorMatch::NearestBev;
  const AnchorTargets nearest = assign_targets(c, anchors, {{turned, 0}});
  EXPECT_EQ(nearest.labels[a0], 1);
  EXPECT_NE(nearest.labels[a0 + 1], 1);  // across: 1.6 x 1.6 m of 3.9 x 1.6, IoU 0.26
  EXPECT_GT(nearest.num_positive, rotated.num_positive);
  // The regression target still carries the whole 40 degrees: the heading is encoded against the anchor's.
  EXPECT_NEAR(nearest.regression[a0 * 7 + 6], 40 * M_PI / 180, 1e-5);
  // At 50 degrees the car snaps to the 90 degree anchor instead.
  turned.heading = 50 * M_PI / 180;
  const AnchorTargets past = assign_targets(c, anchors, {{turned, 0}});
  EXPECT_EQ(past.labels[a0 + 1], 1);
  EXPECT_NE(past.labels[a0], 1);
  // The option round-trips through the config text a checkpoint embeds.
  EXPECT_EQ(parse_config(format_config(c), "formatted").anchor_match, AnchorMatch::NearestBev);
  std::string bad = format_config(c);
  const size_t at = bad.find("anchor_match = nearest_bev");
  ASSERT_NE(at, std::string::npos);
  bad.replace(at, std::string("anchor_match = nearest_bev").size(), "anchor_match = diagonal");
  EXPECT_THROW(parse_config(bad, "bad"), std::exception);
}

TEST(Targets, RotatedNmsKeepsTheBestOfOverlappingBoxes) {
  const std::vector<ScoredBox> boxes = {{{0, 0, 0, 4, 2, 1.5, 0}, 0.9f, 0},
                                        {{0.2, 0, 0, 4, 2, 1.5, 0.05}, 0.8f, 0},
                                        {{10, 0, 0, 4, 2, 1.5, 0}, 0.7f, 0},
                                        {{0.1, 0, 0, 4, 2, 1.5, 0}, 0.6f, 1}};
  const auto kept = rotated_nms(boxes, 0.1, 10);
  ASSERT_EQ(kept.size(), 3u);  // the second overlaps the first; class 1 is NMSed apart
  EXPECT_FLOAT_EQ(kept[0].score, 0.9f);
  EXPECT_FLOAT_EQ(kept[1].score, 0.7f);
  EXPECT_EQ(rotated_nms(boxes, 0.1, 1).size(), 1u);
  // The bounding-circle shortcut changes nothing: the same boxes as greedy NMS over every pair, on crowded scenes.
  sim::Rng rng(11);
  std::vector<ScoredBox> crowd;
  for (int i = 0; i < 400; ++i) {
    crowd.push_back({{rng.uniform(0, 20), rng.uniform(0, 20), 0, rng.uniform(1, 5), rng.uniform(0.5, 2.5), 1.5,
                      rng.uniform(-3.1, 3.1)},
                     static_cast<float>(rng.uniform(0, 1)),
                     0});
  }
  for (double threshold : {0.1, 0.5, 0.8}) {
    std::vector<ScoredBox> sorted = crowd, reference;
    std::stable_sort(sorted.begin(), sorted.end(),
                     [](const ScoredBox& a, const ScoredBox& b) { return a.score > b.score; });
    for (const ScoredBox& b : sorted) {
      bool keep = true;
      for (const ScoredBox& k : reference) keep = keep && bev_iou(k.box, b.box) <= threshold;
      if (keep) reference.push_back(b);
    }
    const auto kept = rotated_nms(crowd, threshold, 1000);
    ASSERT_EQ(kept.size(), reference.size()) << threshold;
    for (size_t i = 0; i < kept.size(); ++i) EXPECT_EQ(kept[i].score, reference[i].score);
  }
}

TEST(Augment, KeepsPointsWithTheirBoxes) {
  DetectorConfig c = small_config();
  Sample s;
  s.gt = {{Box3D{15, 2, -1, 4, 1.7, 1.5, 0.3}, 0}, {Box3D{30, -5, -1, 4, 1.7, 1.5, -1.0}, 0}};
  sim::Rng rng(5);
  PointCloud pts(400, 4);
  for (int i = 0; i < 400; ++i) {
    const Box3D& b = s.gt[static_cast<size_t>(i % 2)].box;
    const double lx = rng.uniform(-1.9, 1.9), ly = rng.uniform(-0.8, 0.8), lz = rng.uniform(-0.7, 0.7);
    pts.row(i) << static_cast<float>(b.x + std::cos(b.heading) * lx - std::sin(b.heading) * ly),
        static_cast<float>(b.y + std::sin(b.heading) * lx + std::cos(b.heading) * ly), static_cast<float>(b.z + lz),
        0.5f;
  }
  s.points = pts;
  for (uint64_t seed = 0; seed < 20; ++seed) {
    Sample a = s;
    sim::Rng r(seed);
    augment(a, c, nullptr, r);
    int inside = 0;
    for (const GroundTruth& g : a.gt) inside += count_points_in_box(g.box, a.points);
    EXPECT_GE(inside, 396) << "seed " << seed;  // a point or two may leave through float rounding on a face
  }
}

}  // namespace
}  // namespace voxeld
