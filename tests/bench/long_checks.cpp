// The long training checks, run as benchmarks (tests/bench/long_checks.sh; not in the test command): each asserts
// what the unit tests assert on shorter runs, at the length where its bar was set, and prints its figures.
//   - end to end: SynthKITTI written to disk (100 frames), the CPU default trained on it for 4 epochs, then scored
//     on the 20 frames it never saw: the moderate car BEV AP40 at IoU 0.5 must pass 30 (an untrained network
//     scores 0);
//   - 50 training steps through the fused path give the reference path's losses: in float64 every step within
//     1e-3, in float32 the first 5 within 5e-3 and the mean within 1% (tests/unit/train_kernels_test.cpp runs 12);
//   - surround detection on every real full scan of ../shared (tests/unit/surround_test.cpp takes every other).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "eval/kitti_eval.h"
#include "net/detector.h"
#include "net/stages.h"
#include "support/surround_check.h"
#include "support/train_checks.h"

namespace voxeld {
namespace {

constexpr int kEndToEndFrames = 100;
constexpr int kEndToEndEpochs = 4;
constexpr double kEndToEndMinBevAp40 = 30.0;

TEST(LongChecks, TrainsOnSynthKittiToAnAp) {
  set_compute_threads(2);
  testing::TempDir dir;
  sim::SynthOptions synth;
  synth.out_dir = dir.file("synth");
  synth.frames = kEndToEndFrames;
  synth.seed = 404;
  synth.images = false;
  sim::write_dataset(synth);
  TrainOptions o;
  o.config = load_config("cpu_default");
  o.config.epochs = kEndToEndEpochs;
  o.train = {{dir.file("synth"), "train", 0}};
  o.out_dir = dir.file("run");
  o.checkpoint_minutes = 1000;
  const TrainResult r = train_detector(o);
  ASSERT_EQ(r.epochs.size(), static_cast<size_t>(kEndToEndEpochs));
  EXPECT_LT(r.epochs.back().train_loss, r.epochs.front().train_loss);
  auto detector = Detector::load(r.checkpoint);
  const Validation v = validate_detector(*detector, {{dir.file("synth"), "val", 0}});
  const auto& car = v.result.classes.at(0);
  const double bev = v.lenient.classes.at(0).curves[static_cast<size_t>(eval::Metric::Bev)][1].ap40;
  std::printf(
      "end to end (%.0f s): Car moderate BEV AP40 %.2f at IoU 0.5 (bar %.0f, x%.2f), %.2f at 0.7; 3D AP40 "
      "%.2f at 0.7\n",
      r.seconds, bev, kEndToEndMinBevAp40, bev / kEndToEndMinBevAp40,
      car.curves[static_cast<size_t>(eval::Metric::Bev)][1].ap40,
      car.curves[static_cast<size_t>(eval::Metric::ThreeD)][1].ap40);
  EXPECT_GT(bev, kEndToEndMinBevAp40);
}

TEST(LongChecks, FiftyStepsInFloat64GiveTheReferenceLossesAtEveryStep) {
  set_compute_threads(2);
  testing::expect_float64_paths_agree(testing::step_losses_both_paths(50, true), 50);
}

TEST(LongChecks, FiftyStepsGiveTheReferenceLosses) {
  set_compute_threads(2);
  testing::expect_float32_paths_agree(testing::step_losses_both_paths(50, false), 50);
}

// Surround detection on every real full scan of ../shared (the unit test takes every other one).
TEST(LongChecks, SurroundOnEveryRealScan) {
  testing::check_surround_on_real_scans(1);
}

}  // namespace
}  // namespace voxeld
