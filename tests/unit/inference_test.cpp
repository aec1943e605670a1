// The inference plan (net/inference.h: BatchNorm folded, fused VFE and RoI pooling) detects what the autograd
// modules detect: the committed models on the real frames of the real-mix benchmark, and a network whose weights
// change between detections.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include "detector/sample.h"
#include "kitti/dataset.h"
#include "net/detector.h"
#include "net/stages.h"
#include "sim/synth_kitti.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

std::string zoo_dir() {
  return std::string(VOXELD_SOURCE_DIR) + "/model/zoo";
}

// The bar: the same boxes within 1e-4 m (and rad), the same scores within 1e-4. One exception, counted
// and returned: a refined box within 2 cm (and 0.02 rad) and its score within 0.05, where a point at the edge of a
// RoI grid point's ball falls on the other side of the radius (the reference and the fused kernels round
// differently, and differently again on each instruction set). On an AVX2-only CPU one box of the 18 frames
// (cpu_default_roi, kitti 000008) moved 7 mm and its RoI score 0.017, with every first-stage box and score equal
// within 1e-4. The callers bound how many such boxes there are.
// Two detections whose scores tie within 1e-4 may come in either order: such a pair is put in the reference's.
bool same_detection(const Detection& a, const Detection& b) {
  const auto x = a.box.as_array(), y = b.box.as_array();
  for (size_t k = 0; k < x.size(); ++k)
    if (std::abs(x[k] - y[k]) > 1e-4) return false;
  return std::abs(a.score - b.score) <= 1e-4 && a.class_index == b.class_index;
}

int expect_same_detections(const std::vector<Detection>& reference, std::vector<Detection> fused,
                           const std::string& what) {
  EXPECT_EQ(fused.size(), reference.size()) << what;
  if (fused.size() != reference.size()) return 0;
  for (size_t i = 0; i < reference.size(); ++i) {
    if (same_detection(reference[i], fused[i])) continue;
    for (size_t j = i + 1; j < fused.size() && std::abs(fused[j].score - reference[i].score) <= 1e-4; ++j)
      if (same_detection(reference[i], fused[j])) {
        std::swap(fused[i], fused[j]);
        break;
      }
  }
  int edge = 0;
  for (size_t i = 0; i < reference.size(); ++i) {
    const auto a = reference[i].box.as_array(), b = fused[i].box.as_array();
    double worst = 0;
    for (size_t k = 0; k < a.size(); ++k) worst = std::max(worst, std::abs(b[k] - a[k]));
    const double score = std::abs(fused[i].score - reference[i].score);
    if ((worst > 1e-4 || score > 1e-4) && worst <= 0.02 && score <= 0.05) {
      ++edge;
    } else {
      for (size_t k = 0; k < a.size(); ++k) EXPECT_NEAR(b[k], a[k], 1e-4) << what << ", detection " << i << ", " << k;
      EXPECT_NEAR(fused[i].score, reference[i].score, 1e-4) << what << ", detection " << i;
    }
    EXPECT_EQ(fused[i].class_index, reference[i].class_index) << what;
  }
  return edge;
}

struct Frame {
  std::string name;
  KittiFrame frame;
};

// The 18 real frames of the real-mix benchmark (kitti val and every kitti_extra frame), where ../shared has them.
std::vector<Frame> real_mix_frames() {
  std::vector<Frame> frames;
  const std::pair<std::string, std::string> sets[] = {{testing::shared_dir() + "/kitti", "val"},
                                                      {testing::shared_dir() + "/kitti_extra", "all"}};
  for (const auto& [root, set] : sets) {
    if (!std::filesystem::is_directory(root + "/training/velodyne")) continue;
    const KittiIndex index = KittiIndex::open(root);
    for (const std::string& id : index.image_set(set)) frames.push_back({root + ":" + id, index.load(id)});
  }
  return frames;
}

TEST(Inference, FusedPlanDetectsWhatTheModulesDoOnRealFrames) {
  set_compute_threads(2);
  const std::vector<Frame> frames = real_mix_frames();
  if (frames.empty()) GTEST_SKIP() << "no ../shared/kitti or ../shared/kitti_extra: the real frames are absent";
  EXPECT_EQ(frames.size(), 18u);
  DetectOptions reference;
  reference.reference = true;
  size_t compared = 0;
  int edge = 0;
  // cpu_three_class_roi: the plan's head computes the residuals at the decoded anchors only (HeadOutput::lazy).
  for (const std::string name : {"cpu_real_roi", "cpu_default_roi", "cpu_default", "cpu_three_class_roi"}) {
    auto detector = Detector::load(zoo_dir() + "/" + name + ".ckpt");
    std::vector<PointCloud> batch;  // the first three frames again, as one batch through the plan
    std::vector<std::vector<Detection>> batch_want;
    for (const Frame& f : frames) {
      const PointCloud points = crop_points(f.frame.points, f.frame.calib, f.frame.image_size, detector->config());
      const auto want = detector->detect(points, nullptr, reference);
      edge += expect_same_detections(want, detector->detect(points), name + " on " + f.name);
      compared += want.size();
      if (batch.size() < 3) batch.push_back(points), batch_want.push_back(want);
      if (detector->config().roi_head) {
        DetectOptions first = reference;
        first.first_stage_only = true;
        const auto want_first = detector->detect(points, nullptr, first);
        first.reference = false;
        // The first stage has no ball query: its boxes agree within 1e-4, every one.
        EXPECT_EQ(expect_same_detections(want_first, detector->detect(points, nullptr, first),
                                         name + " first stage on " + f.name),
                  0)
            << name + " first stage on " + f.name;
      }
    }
    const std::vector<const PointCloud*> clouds = {&batch[0], &batch[1], &batch[2]};
    const auto got = detector->detect_batch(clouds, std::vector<DetectOptions>(3));
    for (size_t i = 0; i < 3; ++i)
      edge += expect_same_detections(batch_want[i], got[i], name + " batch of 3, " + std::to_string(i));
  }
  EXPECT_GT(compared, 100u);  // the models find cars on these frames: the comparison is not of empty lists
  EXPECT_LE(edge * 100, static_cast<int>(compared)) << edge << " refined boxes of " << compared << " moved past 1e-4";
}

// The inference plan against the modules on real frames: the detections compared, at least `at_least` of them, at
// most 2% of the boxes past 1e-4 (the RoI head's ball query ties); returns each frame's reference detections.
std::vector<std::vector<Detection>> expect_plan_as_modules(Detector& detector, const std::vector<Frame>& frames,
                                                           const std::string& what, size_t at_least) {
  DetectOptions reference;
  reference.reference = true;
  std::vector<std::vector<Detection>> found;
  size_t compared = 0;
  int edge = 0;
  for (const Frame& f : frames) {
    const PointCloud points = crop_points(f.frame.points, f.frame.calib, f.frame.image_size, detector.config());
    found.push_back(detector.detect(points, nullptr, reference));
    edge += expect_same_detections(found.back(), detector.detect(points), what + " on " + f.name);
    compared += found.back().size();
  }
  EXPECT_GE(compared, at_least) << what;
  EXPECT_LE(edge * 100, static_cast<int>(compared) * 2)
      << what << ": " << edge << " of " << compared << " boxes moved past 1e-4";
  return found;
}

// A cascade of three RoI heads (issue 46), each stage with the served two-stage model's RoI head: the inference
// plan runs every stage as the modules do, and the cascade's boxes are its own (three refinements, not one).
TEST(Inference, TheCascadesStagesRunInThePlanAsInTheModules) {
  set_compute_threads(2);
  std::vector<Frame> frames = real_mix_frames();
  if (frames.empty()) GTEST_SKIP() << "no ../shared/kitti or ../shared/kitti_extra: the real frames are absent";
  frames.resize(std::min<size_t>(frames.size(), 4));
  auto trained = Detector::load(zoo_dir() + "/cpu_default_roi.ckpt");
  DetectorConfig c = trained->config();
  c.roi_stages = 3;
  Detector cascade(c, 1);
  {
    torch::NoGradGuard no_grad;
    auto from_parameters = trained->impl().network->named_parameters(true);
    auto from_buffers = trained->impl().network->named_buffers(true);
    const auto source = [](std::string name) {  // roi_cascade.K.X <- roi_head.X
      return name.rfind("roi_cascade.", 0) == 0 ? "roi_head" + name.substr(name.find('.', 12)) : name;
    };
    for (auto& p : cascade.impl().network->named_parameters(true)) p.value().copy_(from_parameters[source(p.key())]);
    for (auto& b : cascade.impl().network->named_buffers(true)) b.value().copy_(from_buffers[source(b.key())]);
  }
  const auto found = expect_plan_as_modules(cascade, frames, "cascade", 20);
  size_t differ = 0;
  for (size_t i = 0; i < frames.size(); ++i) {
    const Frame& f = frames[i];
    const auto single = trained->detect(crop_points(f.frame.points, f.frame.calib, f.frame.image_size, c));
    differ += single.size() != found[i].size() ||
              !std::equal(single.begin(), single.end(), found[i].begin(),
                          [](const Detection& a, const Detection& b) { return a.box.x == b.box.x; });
  }
  EXPECT_GE(differ, frames.size() / 2) << "the cascade's detections are not the single head's";
}

// Point-level features in the RoI head (issue 46): the plan, which takes the same feature tensor, detects what the
// modules do.
TEST(Inference, PointFeaturesRunInThePlanAsInTheModules) {
  set_compute_threads(2);
  std::vector<Frame> frames = real_mix_frames();
  if (frames.empty()) GTEST_SKIP() << "no ../shared/kitti or ../shared/kitti_extra: the real frames are absent";
  frames.resize(std::min<size_t>(frames.size(), 3));
  DetectorConfig c = load_config("cpu_default_roi");
  c.roi_point_features = true;
  c.score_threshold = 0.0;  // random weights: every refined proposal, so there is something to compare
  torch::manual_seed(3);
  Detector detector(c, 3);
  expect_plan_as_modules(detector, frames, "point features", 30);
}

// Validation during training detects with weights that change between calls: the plan follows them.
TEST(Inference, ThePlanFollowsWeightsThatChange) {
  set_compute_threads(2);
  auto detector = Detector::load(zoo_dir() + "/cpu_default_roi.ckpt");
  std::vector<PointCloud> clouds;
  std::vector<std::vector<GroundTruth>> gt;
  for (int i = 0; i < 2; ++i) {
    const sim::SynthFrame frame = sim::generate_frame(60 + i, 0, false);
    clouds.push_back(crop_points(frame.points, sim::kitti_calibration(), sim::kitti_image_size(), detector->config()));
    gt.push_back(ground_truth_of(frame.labels, sim::kitti_calibration(), detector->config()));
  }
  DetectOptions reference;
  reference.reference = true;
  const auto before = detector->detect(clouds[0]);
  EXPECT_LE(expect_same_detections(detector->detect(clouds[0], nullptr, reference), before, "before the steps"), 1);
  for (int step = 0; step < 3; ++step) detector->benchmark_train_step(clouds, gt);  // SGD steps, BN statistics too
  const auto after = detector->detect(clouds[0]);
  EXPECT_LE(expect_same_detections(detector->detect(clouds[0], nullptr, reference), after, "after the steps"), 1);
  bool changed = after.size() != before.size();
  for (size_t i = 0; !changed && i < after.size(); ++i) changed = after[i].score != before[i].score;
  EXPECT_TRUE(changed) << "the steps did not change the detections: the test would not see a stale plan";
}

}  // namespace
}  // namespace voxeld
