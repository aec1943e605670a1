// The evaluation against what the official KITTI devkit scored for ../shared/kitti_eval_vectors: every set,
// class, metric and difficulty; AP11 and AP40 within 0.01 and each curve point within 1e-4.
#include "eval/kitti_eval.h"
#include "eval/eval_report.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>

#include "common/error.h"
#include "common/text.h"
#include "support/test_support.h"

namespace voxeld::eval {
namespace {

bool has_vectors() {
  return std::filesystem::exists(testing::eval_vectors_dir() + "/expected.json");
}

#define VOXELD_REQUIRE_EVAL_VECTORS()                                                                    \
  do {                                                                                                   \
    if (!has_vectors())                                                                                  \
      GTEST_SKIP() << "KITTI eval vectors not found at " << testing::eval_vectors_dir() << "; skipping"; \
  } while (0)

std::string curve_key(const std::string& cls, Metric m) {
  std::string lower = cls;
  for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  switch (m) {
    case Metric::Bbox: return lower + "_detection";
    case Metric::Bev: return lower + "_detection_ground";
    case Metric::ThreeD: return lower + "_detection_3d";
    case Metric::Aos: return lower + "_orientation";
  }
  return "";
}

class DevkitConformance : public ::testing::TestWithParam<std::string> {};

TEST_P(DevkitConformance, MatchesOfficialDevkit) {
  VOXELD_REQUIRE_EVAL_VECTORS();
  const std::string set = GetParam();
  const nlohmann::json expected =
      nlohmann::json::parse(text::read_file(testing::eval_vectors_dir() + "/expected.json"))["sets"][set];
  const LoadedEval loaded =
      load_eval_frames(testing::eval_vectors_dir() + "/gt/label_2", testing::eval_vectors_dir() + "/" + set);
  ASSERT_EQ(loaded.frames.size(), 60u);
  const EvalResult result = evaluate(loaded.frames, OverlapSet::strict());
  int curves_checked = 0;
  for (const ClassResult& cr : result.classes) {
    for (Metric m : {Metric::Bbox, Metric::Bev, Metric::ThreeD, Metric::Aos}) {
      const std::string key = curve_key(cr.thresholds.name, m);
      const bool evaluated = cr.evaluated[static_cast<size_t>(m)];
      ASSERT_EQ(evaluated, expected.contains(key)) << set << " " << key;
      if (!evaluated) continue;
      const auto& e = expected[key];
      for (int d = 0; d < 3; ++d) {
        const Curve& c = cr.curves[static_cast<size_t>(m)][static_cast<size_t>(d)];
        const std::string where = set + " " + key + " " + difficulty_name(static_cast<Difficulty>(d));
        EXPECT_NEAR(c.ap40, e["AP40_easy_moderate_hard"][static_cast<size_t>(d)].get<double>(), 0.01) << where;
        EXPECT_NEAR(c.ap11, e["AP11_easy_moderate_hard"][static_cast<size_t>(d)].get<double>(), 0.01) << where;
        for (int k = 0; k < kRecallPoints; ++k) {
          EXPECT_NEAR(c.precision[static_cast<size_t>(k)],
                      e["precision_41pt"][static_cast<size_t>(k)][static_cast<size_t>(d)].get<double>(), 1e-4)
              << where << " point " << k;
        }
        ++curves_checked;
      }
    }
  }
  if (set != "empty") {
    EXPECT_GT(curves_checked, 0);
  }
}

INSTANTIATE_TEST_SUITE_P(EvalVectors, DevkitConformance,
                         ::testing::Values("exact", "perturb_small", "perturb", "perturb_large", "flip",
                                           "shuffled_scores", "duplicates", "dontcare_hits", "vans_as_cars", "empty"),
                         [](const auto& info) { return info.param; });

TEST(KittiEval, PerfectDetectionsGiveTheRecallThresholdCeiling) {
  VOXELD_REQUIRE_EVAL_VECTORS();
  const LoadedEval loaded =
      load_eval_frames(testing::eval_vectors_dir() + "/gt/label_2", testing::eval_vectors_dir() + "/exact");
  const EvalResult r = evaluate(loaded.frames, OverlapSet::strict());
  // n <= 40 boxes: AP40 = (n - 1) / 40, AP11 = ceil(n / 4) / 11 (the vectors' README).
  const ClassResult& ped = r.classes[1];
  ASSERT_EQ(ped.thresholds.name, "Pedestrian");
  EXPECT_EQ(ped.num_gt[0], 2);
  EXPECT_NEAR(ped.curves[0][0].ap40, 2.5, 1e-9);
  EXPECT_NEAR(ped.curves[0][0].ap11, 100.0 / 11.0, 1e-9);
  // ap_ceiling is that figure for every class, metric and difficulty the perfect detections are scored on.
  for (const ClassResult& c : r.classes) {
    for (Metric m : {Metric::Bbox, Metric::Bev, Metric::ThreeD}) {
      if (!c.evaluated[static_cast<size_t>(m)]) continue;
      for (size_t d = 0; d < 3; ++d) {
        const Curve expected = ap_ceiling(c.num_gt[d]);
        EXPECT_NEAR(c.curves[static_cast<size_t>(m)][d].ap40, expected.ap40, 1e-9) << c.thresholds.name << " " << d;
        EXPECT_NEAR(c.curves[static_cast<size_t>(m)][d].ap11, expected.ap11, 1e-9) << c.thresholds.name << " " << d;
      }
    }
  }
  const PerFrameIou iou = per_frame_car_iou(loaded.frames);
  EXPECT_NEAR(iou.mean_over_frames, 1.0, 1e-9);
  EXPECT_TRUE(iou.frames_without_overlap.empty());
}

// A moderate car (40 px tall, unoccluded, untruncated) with its length along the camera's x axis.
KittiObject moderate_car(double x, double z, double l) {
  KittiObject o;
  o.type = "Car";
  o.bbox = {100, 100, 180, 140};
  o.box = {1.5, 1.6, l, x, 1.6, z, 0.0};
  return o;
}

TEST(KittiEval, BoxPrecisionByRangeCountsEachBandsCarsAndErrors) {
  // A car at 20 m found exactly; one at 40 m found 0.5 m too long and 0.3 m too far along the ray (footprints
  // 4.0 x 1.6 and 4.5 x 1.6 overlapping 4.0 x 1.3: IoU 5.2 / 8.4 = 0.62 in BEV and in 3D); one at 45 m unfound.
  EvalFrame f;
  f.id = "000001";
  f.gt = {moderate_car(0, 20, 4.0), moderate_car(0, 40, 4.0), moderate_car(10, 44, 4.0)};
  KittiObject near = f.gt[0], far = moderate_car(0, 40.3, 4.5);
  near.score = 0.9, far.score = 0.8;
  f.det = {near, far};
  const std::vector<CarRangeBand> bands = car_box_precision_by_range({f});
  ASSERT_EQ(bands.size(), 3u);
  EXPECT_EQ(bands[0].cars, 1);
  EXPECT_EQ(bands[0].reach_3d, 1);
  EXPECT_EQ(bands[0].reach_bev, 1);
  EXPECT_NEAR(bands[0].length_error, 0.0, 1e-12);
  EXPECT_EQ(bands[1].cars, 2);
  EXPECT_EQ(bands[1].reach_3d, 0);
  EXPECT_EQ(bands[1].reach_bev, 0);
  EXPECT_EQ(bands[1].overlapped, 1);  // the unfound car has no error to average
  EXPECT_NEAR(bands[1].length_error, 0.5, 1e-9);
  EXPECT_NEAR(bands[1].abs_length_error, 0.5, 1e-9);
  EXPECT_NEAR(bands[1].along_ray_error, 0.3, 1e-9);
  EXPECT_EQ(bands[2].cars, 0);
  // The same figures reach the per-frame IoU view; a better far box (0.1 m too short) reaches 0.7.
  EXPECT_EQ(per_frame_car_iou({f}).by_range[1].cars, 2);
  f.det[1] = moderate_car(0, 40, 3.9);
  EXPECT_EQ(car_box_precision_by_range({f})[1].reach_3d, 1);
  EXPECT_NEAR(car_box_precision_by_range({f})[1].length_error, -0.1, 1e-9);
}

// Recall at one false positive a frame: two frames of two moderate cars each; the detections, by score, are car,
// false, false, car, false, car, so the false positives reach 2 (one a frame) after the second car and 3 after the
// third: 2 of 4 cars, 50%. Without the third false one (scored below the last car) all three cars count: 75%.
TEST(KittiEval, RecallAtOneFalseAFrameCountsTheCarsFoundBeforeTheFramesFalseAlarms) {
  EvalFrame a, b;
  a.id = "000001", b.id = "000002";
  a.gt = {moderate_car(0, 20, 4.0), moderate_car(6, 25, 4.0)};
  b.gt = {moderate_car(0, 15, 4.0), moderate_car(-6, 30, 4.0)};
  auto det = [](KittiObject o, double score) {
    o.score = score;
    return o;
  };
  a.det = {det(a.gt[0], 0.9), det(moderate_car(-8, 12, 4.0), 0.8), det(a.gt[1], 0.6)};
  b.det = {det(moderate_car(8, 12, 4.0), 0.7), det(b.gt[0], 0.4), det(moderate_car(8, 40, 4.0), 0.5)};
  const EvalResult r = evaluate({a, b}, OverlapSet::strict({"Car"}));
  const Curve& moderate_3d = r.classes[0].curves[static_cast<size_t>(Metric::ThreeD)][1];
  EXPECT_EQ(r.classes[0].num_gt[1], 4);
  EXPECT_NEAR(moderate_3d.recall_at_one_false_a_frame, 50.0, 1e-9);
  b.det[2].score = 0.3;  // the third false car now scores below the last true one
  const EvalResult r2 = evaluate({a, b}, OverlapSet::strict({"Car"}));
  EXPECT_NEAR(r2.classes[0].curves[static_cast<size_t>(Metric::ThreeD)][1].recall_at_one_false_a_frame, 75.0, 1e-9);
  EXPECT_NE(format_table(r).find("recall  0.70 | 3D at 1 false a frame: E 0.0%  M 50.0%  H 50.0% (of 0 / 4 / 4)"),
            std::string::npos)
      << format_table(r);
}

// Real-val's counts (13 / 34 / 44 cars): a perfect detector scores 30 / 82.5 / 100 AP40 there, so its easy AP reads
// against 30, not 100; from 41 objects on the sampling reaches every recall point.
TEST(KittiEval, ApCeilingFollowsTheDevkitsRecallSampling) {
  EXPECT_EQ(ap_ceiling(0).ap40, 0.0);
  EXPECT_NEAR(ap_ceiling(1).ap40, 0.0, 1e-9);
  EXPECT_NEAR(ap_ceiling(1).ap11, 100.0 / 11.0, 1e-9);
  EXPECT_NEAR(ap_ceiling(13).ap40, 30.0, 1e-9);
  EXPECT_NEAR(ap_ceiling(13).ap11, 400.0 / 11.0, 1e-9);
  EXPECT_NEAR(ap_ceiling(34).ap40, 82.5, 1e-9);
  EXPECT_NEAR(ap_ceiling(40).ap40, 97.5, 1e-9);
  EXPECT_NEAR(ap_ceiling(41).ap40, 100.0, 1e-9);
  EXPECT_NEAR(ap_ceiling(44).ap40, 100.0, 1e-9);
  EXPECT_NEAR(ap_ceiling(3712).ap40, 100.0, 1e-9);
  for (int n = 1; n < 200; ++n) EXPECT_LE(ap_ceiling(n).ap40, ap_ceiling(n + 1).ap40) << n;
}

TEST(KittiEval, LenientSetLowersOnlyBevAnd3d) {
  const OverlapSet s = OverlapSet::strict(), l = OverlapSet::lenient();
  EXPECT_EQ(s.classes[0].overlap, (std::array<double, 3>{0.7, 0.7, 0.7}));
  EXPECT_EQ(l.classes[0].overlap, (std::array<double, 3>{0.7, 0.5, 0.5}));
  EXPECT_EQ(l.classes[2].overlap, (std::array<double, 3>{0.5, 0.25, 0.25}));
  EXPECT_VOXELD_ERROR(OverlapSet::strict({"Van"}), "cannot evaluate class 'Van'");
}

class EvalInputs : public ::testing::Test {
 protected:
  void SetUp() override {
    std::filesystem::create_directories(dir_.file("gt"));
    std::filesystem::create_directories(dir_.file("det"));
    testing::write_text(dir_.file("gt/000001.txt"),
                        "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n");
    testing::write_text(dir_.file("gt/000002.txt"),
                        "Car 0.00 0 1.55 614.24 181.78 727.31 284.77 1.57 1.73 4.15 1.00 1.75 13.22 1.62\n");
  }
  testing::TempDir dir_;
};

TEST_F(EvalInputs, ResultLineWithoutScore) {
  testing::write_text(dir_.file("det/000001.txt"),
                      "Car -1 -1 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n");
  EXPECT_VOXELD_ERROR(load_eval_frames(dir_.file("gt"), dir_.file("det")), "det/000001.txt:1", "field score",
                      "needs 16 fields");
}

TEST_F(EvalInputs, UnknownClassAndNaN) {
  testing::write_text(dir_.file("det/000001.txt"), "Truck2 -1 -1 0 1 2 3 4 1 1 1 1 1 1 0 0.5\n");
  EXPECT_VOXELD_ERROR(load_eval_frames(dir_.file("gt"), dir_.file("det")), "000001.txt:1", "unknown class 'Truck2'");
  testing::write_text(dir_.file("det/000001.txt"), "Car -1 -1 0 1 2 3 4 1 1 1 1 nan 1 0 0.5\n");
  EXPECT_VOXELD_ERROR(load_eval_frames(dir_.file("gt"), dir_.file("det")), "000001.txt:1", "field y",
                      "not a finite number");
}

TEST_F(EvalInputs, ResultForAFrameWithoutGroundTruth) {
  testing::write_text(dir_.file("det/000009.txt"), "");
  EXPECT_VOXELD_ERROR(load_eval_frames(dir_.file("gt"), dir_.file("det")), "000009.txt",
                      "result file for frame 000009, which has no ground truth");
}

TEST_F(EvalInputs, GroundTruthFrameWithoutResultsCountsAsNoDetections) {
  testing::write_text(dir_.file("det/000001.txt"),
                      "Car -1 -1 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59 0.9\n");
  const LoadedEval loaded = load_eval_frames(dir_.file("gt"), dir_.file("det"));
  ASSERT_EQ(loaded.missing_results, std::vector<std::string>{"000002"});
  const EvalResult r = evaluate(loaded.frames, OverlapSet::strict({"Car"}));
  // Two moderate cars (heights 26.8 and 103 px), one found. The devkit samples one threshold per true positive,
  // so a single TP fills only the first curve point: AP40 = 0, AP11 = 1/11.
  EXPECT_EQ(r.classes[0].num_gt[1], 2);
  const Curve& c = r.classes[0].curves[static_cast<size_t>(Metric::ThreeD)][1];
  EXPECT_NEAR(c.precision[0], 1.0, 1e-12);
  EXPECT_NEAR(c.precision[1], 0.0, 1e-12);
  EXPECT_NEAR(c.ap11, 100.0 / 11.0, 1e-9);
  EXPECT_NEAR(c.ap40, 0.0, 1e-12);
  EXPECT_VOXELD_ERROR(load_eval_frames(dir_.file("gt"), dir_.file("det"), {"000003"}),
                      "no ground truth for frame 000003");
}

// Two label directories scored as one set against one result directory (real frames of several trees).
TEST_F(EvalInputs, SeveralLabelDirectoriesScoreAsOneSet) {
  std::filesystem::create_directories(dir_.file("gt2"));
  testing::write_text(dir_.file("gt2/000007.txt"),
                      "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n");
  testing::write_text(dir_.file("det/000007.txt"),
                      "Car -1 -1 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59 0.9\n");
  const LoadedEval loaded = load_eval_frames({{dir_.file("gt"), {}}, {dir_.file("gt2"), {}}}, dir_.file("det"));
  std::vector<std::string> ids;
  for (const EvalFrame& f : loaded.frames) ids.push_back(f.id);
  EXPECT_EQ(ids, (std::vector<std::string>{"000001", "000002", "000007"}));
  EXPECT_EQ(loaded.missing_results, (std::vector<std::string>{"000001", "000002"}));
  EXPECT_EQ(evaluate(loaded.frames, OverlapSet::strict({"Car"})).classes[0].num_gt[1], 3);
  // Frame ids choose their directory; one id from two directories is refused, as is a result of neither.
  EXPECT_EQ(
      load_eval_frames({{dir_.file("gt"), {"000002"}}, {dir_.file("gt2"), {"000007"}}}, dir_.file("det")).frames.size(),
      2u);
  EXPECT_VOXELD_ERROR(load_eval_frames({{dir_.file("gt"), {}}, {dir_.file("gt2"), {}}, {dir_.file("gt"), {"000001"}}},
                                       dir_.file("det")),
                      "frame 000001 is selected from both");
  EXPECT_VOXELD_ERROR(load_eval_frames({{dir_.file("gt"), {}}}, dir_.file("det")), "det/000007.txt",
                      "no ground truth in");
}

// KITTI trees each number their frames from 000000: trees whose ids collide are scored as one set with a result
// directory each, and the report is the one of the same frames renamed apart into one tree.
TEST_F(EvalInputs, TreesWhoseFrameIdsCollideScoreWithAResultDirectoryEach) {
  const std::string far_car = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59";
  const std::string near_car = "Car 0.00 0 1.55 614.24 181.78 727.31 284.77 1.57 1.73 4.15 1.00 1.75 13.22 1.62";
  for (const char* d : {"gt2", "det2", "pooled_gt", "pooled_det"}) std::filesystem::create_directories(dir_.file(d));
  // Tree 2's 000001 holds the near car, found 0.4 m off; tree 1's 000002 holds it found exactly, 000001 missed.
  testing::write_text(dir_.file("gt2/000001.txt"), near_car + "\n");
  testing::write_text(dir_.file("det/000002.txt"), near_car + " 0.8\n");
  testing::write_text(dir_.file("det2/000001.txt"),
                      "Car -1 -1 1.55 614.24 181.78 727.31 284.77 1.57 1.73 4.15 1.40 1.75 13.22 1.62 0.9\n");
  for (const char* f : {"000001", "000002"}) {
    std::filesystem::copy_file(dir_.file(std::string("gt/") + f + ".txt"),
                               dir_.file(std::string("pooled_gt/") + f + ".txt"));
  }
  std::filesystem::copy_file(dir_.file("gt2/000001.txt"), dir_.file("pooled_gt/100001.txt"));
  std::filesystem::copy_file(dir_.file("det/000002.txt"), dir_.file("pooled_det/000002.txt"));
  std::filesystem::copy_file(dir_.file("det2/000001.txt"), dir_.file("pooled_det/100001.txt"));

  const LoadedEval paired =
      load_eval_frames({{dir_.file("gt"), {}, dir_.file("det")}, {dir_.file("gt2"), {}, dir_.file("det2")}}, "");
  std::vector<std::string> ids;
  for (const EvalFrame& f : paired.frames) ids.push_back(f.id);
  EXPECT_EQ(ids, (std::vector<std::string>{"1/000001", "1/000002", "2/000001"}));
  EXPECT_EQ(paired.missing_results, std::vector<std::string>{"1/000001"});
  const LoadedEval pooled = load_eval_frames(dir_.file("pooled_gt"), dir_.file("pooled_det"));
  const auto sets = {OverlapSet::strict({"Car"}), OverlapSet::lenient({"Car"})};
  const auto got = evaluate(paired.frames, sets), want = evaluate(pooled.frames, sets);
  ASSERT_EQ(got.size(), want.size());
  for (size_t s = 0; s < got.size(); ++s) {
    EXPECT_EQ(got[s].classes[0].num_gt, want[s].classes[0].num_gt);
    for (size_t m = 0; m < got[s].classes[0].curves.size(); ++m) {
      for (size_t d = 0; d < 3; ++d) {
        EXPECT_DOUBLE_EQ(got[s].classes[0].curves[m][d].ap40, want[s].classes[0].curves[m][d].ap40) << s << m << d;
        EXPECT_DOUBLE_EQ(got[s].classes[0].curves[m][d].ap11, want[s].classes[0].curves[m][d].ap11) << s << m << d;
      }
    }
  }
  EXPECT_EQ(got[0].classes[0].num_gt[1], 3);  // both trees' moderate cars
  // Tree 2's detection, 0.4 m across a 1.73 m wide car (3D IoU about 0.6), is a true positive at IoU 0.5 only.
  const size_t three_d = static_cast<size_t>(Metric::ThreeD);
  EXPECT_GT(got[1].classes[0].curves[three_d][1].ap11, got[0].classes[0].curves[three_d][1].ap11);
  // One result directory for both trees cannot tell their 000001s apart; a set needs some result directory.
  EXPECT_VOXELD_ERROR(load_eval_frames({{dir_.file("gt"), {}}, {dir_.file("gt2"), {}}}, dir_.file("det")),
                      "frame 000001 is selected from both", "give each its own result directory");
  EXPECT_VOXELD_ERROR(load_eval_frames({{dir_.file("gt"), {}, dir_.file("det")}, {dir_.file("gt2"), {}}}, ""),
                      "gt2: no result directory");
  // A result of a frame that only the other set's tree has is refused against the set that reads it.
  testing::write_text(dir_.file("det2/000002.txt"), "");
  EXPECT_VOXELD_ERROR(
      load_eval_frames({{dir_.file("gt"), {}, dir_.file("det")}, {dir_.file("gt2"), {}, dir_.file("det2")}}, ""),
      "det2/000002.txt", "no ground truth in", "gt2");
}

}  // namespace
}  // namespace voxeld::eval

namespace voxeld::eval {
namespace {

// The interval is numpy's percentile (linear between closest ranks): for 1..10 at 90%, 1.45 and 9.55.
TEST(Bootstrap, PercentileIntervalIsLinearBetweenRanks) {
  const ApInterval a = percentile_interval({10, 9, 8, 7, 6, 5, 4, 3, 2, 1}, 0.9);
  EXPECT_DOUBLE_EQ(a.low, 1.45);
  EXPECT_DOUBLE_EQ(a.high, 9.55);
  const ApInterval one = percentile_interval({42}, 0.9);
  EXPECT_EQ(one.low, 42);
  EXPECT_EQ(one.high, 42);
  EXPECT_THROW((BootstrapOptions{10, 1.0, 0}.validate()), Error);
  EXPECT_THROW((BootstrapOptions{-1, 0.9, 0}.validate()), Error);
}

// Each sample's AP is the AP of the frames it drew, scored as a set of its own: the interval computed here by hand
// (the samples' frames copied into sets, each evaluated, the APs sorted and interpolated) is the one evaluate gives.
TEST(Bootstrap, IntervalsAreThoseOfTheResampledSetsScoredOnTheirOwn) {
  VOXELD_REQUIRE_EVAL_VECTORS();
  const LoadedEval loaded =
      load_eval_frames(testing::eval_vectors_dir() + "/gt/label_2", testing::eval_vectors_dir() + "/perturb");
  const std::vector<EvalFrame> frames(loaded.frames.begin(), loaded.frames.begin() + 12);
  const OverlapSet strict = OverlapSet::strict({"Car"});
  const BootstrapOptions bootstrap{40, 0.9, 7};
  const EvalResult with = evaluate(frames, std::vector<OverlapSet>{strict}, bootstrap).front();
  const EvalResult without = evaluate(frames, strict);
  ASSERT_EQ(with.bootstrap_samples, 40);
  const size_t m3d = static_cast<size_t>(Metric::ThreeD), mbev = static_cast<size_t>(Metric::Bev);
  for (size_t d = 0; d < 3; ++d)
    EXPECT_EQ(with.classes[0].curves[m3d][d].ap40, without.classes[0].curves[m3d][d].ap40) << "the point estimate";
  std::vector<double> ap3d, apbev;
  for (int b = 0; b < bootstrap.samples; ++b) {
    std::vector<EvalFrame> drawn;
    for (size_t i : bootstrap_sample(frames.size(), bootstrap.seed, b)) drawn.push_back(frames[i]);
    const EvalResult r = evaluate(drawn, strict);
    ap3d.push_back(r.classes[0].curves[m3d][1].ap40);
    apbev.push_back(r.classes[0].curves[mbev][1].ap40);
  }
  const auto by_hand = [](std::vector<double> v, double q) {
    std::sort(v.begin(), v.end());
    const double h = q * static_cast<double>(v.size() - 1);
    const size_t lo = static_cast<size_t>(h);
    return v[lo] + (h - static_cast<double>(lo)) * (v[std::min(lo + 1, v.size() - 1)] - v[lo]);
  };
  EXPECT_NEAR(with.classes[0].ap40_interval[m3d][1].low, by_hand(ap3d, 0.05), 1e-9);
  EXPECT_NEAR(with.classes[0].ap40_interval[m3d][1].high, by_hand(ap3d, 0.95), 1e-9);
  EXPECT_NEAR(with.classes[0].ap40_interval[mbev][1].low, by_hand(apbev, 0.05), 1e-9);
  EXPECT_NEAR(with.classes[0].ap40_interval[mbev][1].high, by_hand(apbev, 0.95), 1e-9);
  EXPECT_LT(with.classes[0].ap40_interval[m3d][1].low, with.classes[0].ap40_interval[m3d][1].high)
      << "12 frames of different content give different samples";

  // Every frame alike: each sample is the set again, and the interval is the point.
  const std::vector<EvalFrame> same(8, frames[1]);
  const EvalResult flat = evaluate(same, std::vector<OverlapSet>{strict}, bootstrap).front();
  EXPECT_EQ(flat.classes[0].ap40_interval[mbev][1].low, flat.classes[0].curves[mbev][1].ap40);
  EXPECT_EQ(flat.classes[0].ap40_interval[mbev][1].high, flat.classes[0].curves[mbev][1].ap40);
}

}  // namespace
}  // namespace voxeld::eval
