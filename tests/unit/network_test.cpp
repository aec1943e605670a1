// The LibTorch parts: the loss on hand-computed values, the folded Conv3D against LibTorch's own, checkpoints,
// and learning itself (overfitting one real frame; an end-to-end run on SynthKITTI).
#include <gtest/gtest.h>

#include <cctype>

#include <random>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <numeric>

#include "common/error.h"
#include "common/text.h"
#include "detector/box_fusion.h"
#include "detector/sample.h"
#include "geometry/iou.h"
#include "io/zip_archive.h"
#include "kitti/dataset.h"
#include "net/stages.h"
#include "net/trainer.h"
#include "sim/synth_kitti.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

double bce(double logit, double target) {
  const double p = 1 / (1 + std::exp(-logit));
  return -(target * std::log(p) + (1 - target) * std::log(1 - p));
}

double smooth_l1(double d) {
  const double beta = 1.0 / 9.0;
  return std::abs(d) < beta ? 0.5 * d * d / beta : std::abs(d) - 0.5 * beta;
}

TEST(Loss, PaperLossOnHandComputedValues) {
  DetectorConfig c = load_config("kitti_voxelnet");  // loss = paper, weights 1.5 / 1.0 / 1.0
  net::HeadOutput out;
  out.cls = torch::tensor({{2.0f, -1.0f, 0.5f, 3.0f}});  // (1, 4)
  out.reg = torch::zeros({1, 4, 7});
  out.reg[0][0][0] = 0.5f;   // positive 0: residual 0.5 against target 0.1
  out.reg[0][2][6] = 0.05f;  // positive 2: 0.05 against 0
  net::TargetBatch t;
  t.labels = torch::tensor({{1, 0, 1, -1}}, torch::kInt64);
  t.regression = torch::zeros({1, 4, 7});
  t.regression[0][0][0] = 0.1f;
  t.direction = torch::full({1, 4}, -1, torch::kInt64);
  const net::Losses l = net::compute_losses(c, out, t);
  const double pos = (bce(2.0, 1) + bce(0.5, 1)) / 2, neg = bce(-1.0, 0);
  const double reg = (smooth_l1(0.4) + smooth_l1(0.05)) / 2;
  EXPECT_NEAR(l.positive_cls, pos, 1e-6);
  EXPECT_NEAR(l.negative_cls, neg, 1e-6);
  EXPECT_NEAR(l.regression, reg, 1e-6);
  EXPECT_NEAR(l.total.item<double>(), 1.5 * pos + 1.0 * neg + reg, 1e-5);
  EXPECT_EQ(l.positives, 2);
}

TEST(Loss, FocalLossAndDirection) {
  DetectorConfig c = load_config("cpu_default");  // focal, direction classifier
  net::HeadOutput out;
  out.cls = torch::tensor({{1.0f, -2.0f}});
  out.reg = torch::zeros({1, 2, 7});
  out.dir = torch::tensor({{{2.0f, 0.0f}, {0.0f, 0.0f}}});
  net::TargetBatch t;
  t.labels = torch::tensor({{1, 0}}, torch::kInt64);
  t.regression = torch::zeros({1, 2, 7});
  t.direction = torch::tensor({{1, -1}}, torch::kInt64);
  const net::Losses l = net::compute_losses(c, out, t);
  const double p1 = 1 / (1 + std::exp(-1.0)), p2 = 1 / (1 + std::exp(2.0));
  EXPECT_NEAR(l.positive_cls, 0.25 * std::pow(1 - p1, 2) * bce(1.0, 1), 1e-6);
  EXPECT_NEAR(l.negative_cls, 0.75 * std::pow(p2, 2) * bce(-2.0, 0), 1e-6);
  EXPECT_NEAR(l.direction, -std::log(1 / (1 + std::exp(2.0))), 1e-6);  // softmax([2, 0])[1]
}

// Distillation: the teacher's probabilities blend into the anchors' targets, (1 - a) x label + a x teacher.
TEST(Loss, TeacherScoresBlendIntoThePaperLossTargets) {
  DetectorConfig c = load_config("kitti_voxelnet");  // paper loss
  net::HeadOutput out;
  out.cls = torch::tensor({{2.0f, -1.0f, 0.5f, 3.0f}});
  out.reg = torch::zeros({1, 4, 7});
  net::TargetBatch t;
  t.labels = torch::tensor({{1, 0, 1, -1}}, torch::kInt64);
  t.regression = torch::zeros({1, 4, 7});
  t.direction = torch::full({1, 4}, -1, torch::kInt64);
  c.distill_alpha = 0.4;
  net::Teacher teacher;
  teacher.scores = torch::tensor({{0.9f, 0.3f, 0.2f, 0.7f}});
  const net::Losses l = net::compute_losses(c, out, t, {}, &teacher);
  const double pos = (bce(2.0, 0.6 + 0.4 * 0.9) + bce(0.5, 0.6 + 0.4 * 0.2)) / 2, neg = bce(-1.0, 0.4 * 0.3);
  EXPECT_NEAR(l.positive_cls, pos, 1e-6);
  EXPECT_NEAR(l.negative_cls, neg, 1e-6);
  // The same loss without the teacher differs: the test can see the blend.
  EXPECT_GT(std::abs(net::compute_losses(c, out, t).negative_cls - neg), 0.1);
  teacher.scores = torch::zeros({1, 3});
  EXPECT_THROW(net::compute_losses(c, out, t, {}, &teacher), Error);  // another anchor count
}

// With the focal loss, a soft target's weight is |target - p|^gamma (quality focal loss).
TEST(Loss, TeacherScoresGiveTheQualityFocalLoss) {
  DetectorConfig c = load_config("cpu_default");  // focal, alpha 0.25, gamma 2
  net::HeadOutput out;
  out.cls = torch::tensor({{1.0f, -2.0f}});
  out.reg = torch::zeros({1, 2, 7});
  out.dir = torch::zeros({1, 2, 2});
  net::TargetBatch t;
  t.labels = torch::tensor({{1, 0}}, torch::kInt64);
  t.regression = torch::zeros({1, 2, 7});
  t.direction = torch::tensor({{1, -1}}, torch::kInt64);
  c.distill_alpha = 0.5;
  net::Teacher teacher;
  teacher.scores = torch::tensor({{0.6f, 0.4f}});
  const net::Losses l = net::compute_losses(c, out, t, {}, &teacher);
  const double p1 = 1 / (1 + std::exp(-1.0)), p2 = 1 / (1 + std::exp(2.0));
  const double y1 = 0.5 + 0.5 * 0.6, y2 = 0.5 * 0.4;
  EXPECT_NEAR(l.positive_cls, 0.25 * std::pow(std::abs(y1 - p1), 2) * bce(1.0, y1), 1e-6);
  EXPECT_NEAR(l.negative_cls, 0.75 * std::pow(std::abs(y2 - p2), 2) * bce(-2.0, y2), 1e-6);
}

TEST(FoldedConv3d, EqualsLibTorchConv3d) {
  torch::manual_seed(1);
  for (int stride : {1, 2}) {
    for (int pad : {0, 1}) {
      net::FoldedConv3d folded(5, 4, stride, pad);
      const auto x = torch::randn({2, 5, 6, 7, 9});
      const auto expected = torch::conv3d(x, folded->weight, {}, {stride, 1, 1}, {pad, 1, 1});
      const auto got = folded(x);
      ASSERT_EQ(got.sizes(), expected.sizes());
      EXPECT_LT((got - expected).abs().max().item<double>(), 1e-5) << "stride " << stride << " pad " << pad;
    }
  }
}

TEST(Checkpoint, RoundTripAndClearErrors) {
  testing::TempDir dir;
  const DetectorConfig c = load_config("cpu_default");
  Detector a(c, 7);
  a.save(dir.file("a.ckpt"), {3, 120, "unit test"});
  CheckpointMeta meta;
  const auto b = Detector::load(dir.file("a.ckpt"), &meta);
  EXPECT_EQ(meta.epoch, 3);
  EXPECT_EQ(meta.step, 120);
  EXPECT_EQ(meta.notes, "unit test");
  EXPECT_EQ(format_config(b->config()), format_config(c));
  // Same weights: the same detections on the same cloud.
  sim::SynthFrame frame = sim::generate_frame(1, 0, false);
  const PointCloud points = crop_points(frame.points, sim::kitti_calibration(), sim::kitti_image_size(), c);
  const auto da = a.detect(points), db = b->detect(points);
  ASSERT_EQ(da.size(), db.size());
  for (size_t i = 0; i < da.size(); ++i) EXPECT_FLOAT_EQ(da[i].score, db[i].score);
  // float16 weights (voxeld export): half the file, read back into float32, nearly the same detections.
  a.save(dir.file("half.ckpt"), {3, 120, "unit test"}, true);
  EXPECT_LT(std::filesystem::file_size(dir.file("half.ckpt")), std::filesystem::file_size(dir.file("a.ckpt")) * 6 / 10);
  const auto half = Detector::load(dir.file("half.ckpt"));
  DetectOptions every;
  every.score_threshold = 0;  // the untrained model's scores sit below the default threshold
  auto scores = [&](Detector& d) {
    std::vector<float> out;
    for (const Detection& det : d.detect(points, nullptr, every)) out.push_back(det.score);
    std::sort(out.begin(), out.end());
    return out;
  };
  const auto full_scores = scores(a), half_scores = scores(*half);
  ASSERT_GT(full_scores.size(), 10u);
  ASSERT_EQ(half_scores.size(), full_scores.size());
  for (size_t i = 0; i < full_scores.size(); ++i) EXPECT_NEAR(half_scores[i], full_scores[i], 1e-2);

  // A damaged file, a file that is not a checkpoint, a missing file.
  std::string bytes = text::read_file(dir.file("a.ckpt"));
  text::write_file_atomic(dir.file("cut.ckpt"), bytes.substr(0, bytes.size() / 2));
  EXPECT_VOXELD_ERROR(Detector::load(dir.file("cut.ckpt")), "cut.ckpt", "damaged or not a voxeld checkpoint");
  text::write_file_atomic(dir.file("text.ckpt"), "hello");
  EXPECT_VOXELD_ERROR(Detector::load(dir.file("text.ckpt")), "text.ckpt", "damaged or not a voxeld checkpoint");
  EXPECT_VOXELD_ERROR(Detector::load(dir.file("none.ckpt")), "none.ckpt", "no such checkpoint");
}

// A checkpoint's records are checked against their CRC-32 before LibTorch reads them: the byte of issue 14 (in
// data.pkl of the committed cpu_default_roi.ckpt, where it made a load grow past 15 GB) is an error naming the
// record, and so is every other single flipped byte that changes what a load reads; none crashes or throws
// anything but voxeld's error.
TEST(Checkpoint, FlippedBytesAreClearErrorsBeforeAnythingIsAllocated) {
  const std::string zoo = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default_roi.ckpt";
  if (!std::filesystem::exists(zoo)) GTEST_SKIP() << "no committed model at " << zoo;
  const std::string bytes = text::read_file(zoo);
  ASSERT_GT(verify_zip_archive(zoo).size(), 100u);
  testing::TempDir dir;
  std::string flipped = bytes;
  ASSERT_EQ(flipped[5022021], '\0');
  flipped[5022021] = 0x39;
  text::write_file_atomic(dir.file("flip.ckpt"), flipped);
  EXPECT_VOXELD_ERROR(Detector::load(dir.file("flip.ckpt")), "flip.ckpt", "record 'roi_half.ckpt/data.pkl'", "CRC-32");
  // A size in the central directory, the record count, a local header.
  const std::vector<ZipRecord> records = verify_zip_archive(zoo);
  std::mt19937 rng(14);
  int loaded = 0, refused = 0;
  for (int i = 0; i < 40; ++i) {
    std::string b = bytes;
    const size_t at = i < 20 ? records.back().offset + records.back().size +
                                   rng() % (b.size() - records.back().offset - records.back().size)
                             : rng() % b.size();  // the first 20 in the headers and directory after the last record
    b[at] = static_cast<char>(b[at] ^ (1 + rng() % 255));
    text::write_file_atomic(dir.file("f.ckpt"), b);
    try {
      Detector::load(dir.file("f.ckpt"));
      ++loaded;  // a byte no load reads (a comment, padding, a local header's copy of a name)
    } catch (const Error& e) {
      EXPECT_EQ(e.kind(), Error::Kind::InvalidInput) << e.what();
      EXPECT_NE(std::string(e.what()).find("f.ckpt"), std::string::npos) << e.what();
      ++refused;
    }
  }
  EXPECT_GT(refused, 25) << loaded << " loaded";
}

TEST(Checkpoint, ResumingUnderAnotherConfigIsAnError) {
  testing::TempDir dir;
  sim::SynthOptions synth;
  synth.out_dir = dir.file("synth");
  synth.frames = 3;
  synth.images = false;
  sim::write_dataset(synth);
  TrainOptions o;
  o.config = load_config("cpu_default");
  o.config.epochs = 1;
  o.train = {{dir.file("synth"), "train", 2}};
  o.out_dir = dir.file("run");
  train_detector(o);
  EXPECT_TRUE(std::filesystem::exists(dir.file("run/latest.ckpt")));
  EXPECT_TRUE(std::filesystem::exists(dir.file("run/epoch_1.ckpt")));
  EXPECT_TRUE(std::filesystem::exists(dir.file("run/losses.csv")));
  o.resume = true;
  o.config.lr = 0.001;
  EXPECT_VOXELD_ERROR(train_detector(o), "latest.ckpt", "was trained with another config");
}

// The seed's ablation rows are configurations: hand-crafted BEV maps, one VFE layer, stacked VFE without and with
// the Conv3D middle layers. Each builds, trains a step and detects.
TEST(Ablation, EveryVariantBuildsTrainsAndDetects) {
  set_compute_threads(2);
  sim::SynthFrame frame = sim::generate_frame(2, 0, false);
  const auto labels = parse_labels(format_labels(frame.labels), "synthetic");
  struct Variant {
    VfeKind vfe;
    MiddleKind middle;
    bool roi_head;
  };
  for (const Variant& v :
       {Variant{VfeKind::HandcraftedBev, MiddleKind::None, false}, Variant{VfeKind::Single, MiddleKind::None, false},
        Variant{VfeKind::Stacked, MiddleKind::None, false}, Variant{VfeKind::Stacked, MiddleKind::Conv3d, false},
        Variant{VfeKind::Stacked, MiddleKind::Sparse, false}, Variant{VfeKind::Stacked, MiddleKind::Conv3d, true},
        Variant{VfeKind::Stacked, MiddleKind::Sparse, true}, Variant{VfeKind::Mean, MiddleKind::Sparse, true}}) {
    DetectorConfig c = load_config("cpu_default");
    c.vfe = v.vfe;
    c.middle = v.middle;
    c.roi_head = v.roi_head;
    const std::string name = std::to_string(static_cast<int>(v.vfe)) + " " +
                             std::to_string(static_cast<int>(v.middle)) + (v.roi_head ? " roi" : "");
    Detector detector(c);
    const PointCloud points = crop_points(frame.points, sim::kitti_calibration(), sim::kitti_image_size(), c);
    const double loss = detector.benchmark_train_step({points}, {ground_truth_of(labels, sim::kitti_calibration(), c)});
    EXPECT_TRUE(std::isfinite(loss)) << name;
    EXPECT_GT(loss, 0) << name;
    StageTimes times;
    EXPECT_NO_THROW(detector.detect(points, &times)) << name;
    EXPECT_EQ(times.roi_head > 0, v.roi_head) << name;
    EXPECT_GT(network_gflops(c, detector.last_voxel_count()), 0) << name;
  }
}

// The RoI head's view of the sparse levels: a strided conv centres output site o on input o * 2 - 1 + 1 = 2o, so a
// level's voxel centres (from roi_levels_of) must land on the centres of the input voxels the kernels centre on.
TEST(SecondStage, LevelGeometryFollowsTheStridedConvolutions) {
  DetectorConfig c = load_config("kitti_voxel_rcnn");
  c.roi_levels = {1, 2, 3, 4}, c.roi_query_ranges = {1, 1, 1, 1};
  const std::vector<net::RoiLevel> levels = net::roi_levels_of(c);
  ASSERT_EQ(levels.size(), 4u);
  EXPECT_EQ(levels[1].channels, 32);
  for (size_t a = 0; a < 3; ++a) EXPECT_NEAR(levels[3].voxel_size[a], c.voxel_size[a] * 8, 1e-12);
  // Sites at multiples of 8 are kernel centres at every level.
  const auto sites =
      torch::tensor({0, 8, 24, 32, 0, 16, 48, 96, 0, 7, 21, 33, 0, 24, 400, 1000}, torch::kInt64).reshape({4, 4});
  net::Int3 shape{c.grid()[2], c.grid()[1], c.grid()[0]};
  torch::Tensor in = sites;
  for (size_t k = 1; k < levels.size(); ++k) {
    const net::Rulebook r = net::strided_rulebook(in, shape, {3, 3, 3}, {2, 2, 2}, {1, 1, 1});
    const auto centre_input = r.neighbours.select(1, 13);  // kernel offset (1, 1, 1)
    int checked = 0;
    for (int64_t o = 0; o < r.num_out; ++o) {
      const int64_t i = centre_input[o].item<int64_t>();
      if (i < 0) continue;
      ++checked;
      for (int a = 0; a < 3; ++a) {  // index columns are (z, y, x); sizes and origins (x, y, z)
        const auto col = static_cast<int64_t>(3 - a);
        const double out_centre =
            levels[k].origin[static_cast<size_t>(a)] +
            (r.out_indices[o][col].item<int64_t>() + 0.5) * levels[k].voxel_size[static_cast<size_t>(a)];
        const double in_centre = levels[k - 1].origin[static_cast<size_t>(a)] +
                                 (in[i][col].item<int64_t>() + 0.5) * levels[k - 1].voxel_size[static_cast<size_t>(a)];
        EXPECT_NEAR(out_centre, in_centre, 1e-9) << "level " << k + 1 << " axis " << a;
      }
    }
    EXPECT_GE(checked, 3) << "level " << k + 1;  // the three aligned sites at least
    in = r.out_indices, shape = r.out_shape;
  }
}

// A config trained on one frame, 250 steps: no augmentation, batch 1.
DetectorConfig overfit_config(const std::string& name) {
  DetectorConfig c = load_config(name);
  c.aug_gt_sampling = 0, c.aug_object_rotation = 0, c.aug_object_translation = 0, c.aug_global_rotation = 0;
  c.aug_flip = false, c.aug_global_scale = {1, 1};
  c.epochs = 250;
  c.batch_size = 1;
  return c;
}

// Training on the given frames alone: a KITTI root in dir/kitti holding only them, linked from the shared copy
// (the `unlabelled` ones with empty label files), and the run's options (out: dir/run).
TrainOptions options_on_frames(const DetectorConfig& c, const testing::TempDir& dir,
                               const std::vector<std::string>& ids, const std::vector<std::string>& unlabelled = {}) {
  for (const char* sub : {"velodyne", "label_2", "calib", "image_2"}) {
    std::filesystem::create_directories(dir.file(std::string("kitti/training/") + sub));
  }
  const std::string src = testing::kitti_dir() + "/training/";
  for (const std::string& id : ids)
    for (const auto& [sub, ext] : std::vector<std::pair<std::string, std::string>>{
             {"velodyne", ".bin"}, {"label_2", ".txt"}, {"calib", ".txt"}, {"image_2", ".png"}}) {
      const std::string to = dir.file("kitti/training/" + sub + "/" + id + ext);
      if (sub == "label_2" && std::find(unlabelled.begin(), unlabelled.end(), id) != unlabelled.end())
        text::write_file_atomic(to, "");
      else
        std::filesystem::create_symlink(src + sub + "/" + id + ext, to);
    }
  TrainOptions o;
  o.config = c;
  o.train = {{dir.file("kitti"), "all", 0}};
  o.out_dir = dir.file("run");
  o.checkpoint_minutes = 1000;
  return o;
}

// The config trained on the given frames alone; returns the trained checkpoint.
std::string train_on_frames(const DetectorConfig& c, const testing::TempDir& dir, const std::vector<std::string>& ids) {
  return train_detector(options_on_frames(c, dir, ids)).checkpoint;
}

// Frame 000008 alone (six cars).
std::string train_on_frame_8(const DetectorConfig& c, const testing::TempDir& dir) {
  return train_on_frames(c, dir, {"000008"});
}

// How well detections recover a frame's cars: each car of the config's class 0 with 50 points or more inside the
// range, the best 3D IoU a detection reaches with it.
struct CarRecovery {
  std::vector<double> best;  // a car each
  int recovered = 0;         // best > 0.7
  double mean() const { return best.empty() ? 0 : std::accumulate(best.begin(), best.end(), 0.0) / best.size(); }
};
CarRecovery recovery_of(const std::vector<Detection>& dets, const KittiFrame& frame, const DetectorConfig& c) {
  CarRecovery r;
  for (const GroundTruth& g : ground_truth_of(frame.labels, *frame.calib, c)) {
    if (g.class_index != 0 || count_points_in_box(g.box, frame.points) < 50) continue;
    if (g.box.x > c.point_range[3] || std::abs(g.box.y) > c.point_range[4]) continue;
    double best = 0;
    for (const Detection& d : dets) best = std::max(best, iou_3d(d.box, g.box));
    r.best.push_back(best);
    r.recovered += best > 0.7;
  }
  return r;
}

// Overfitting one real frame: a few hundred steps without augmentation recover its cars.
TEST(Learning, OverfitsOneRealFrame) {
  VOXELD_REQUIRE_KITTI();
  set_compute_threads(2);
  DetectorConfig c = overfit_config("cpu_default");
  c.lr = 0.003;
  testing::TempDir dir;
  auto detector = Detector::load(train_on_frame_8(c, dir));
  const KittiFrame frame = KittiIndex::open(dir.file("kitti")).load("000008");
  const CarRecovery r =
      recovery_of(detector->detect(crop_points(frame.points, frame.calib, frame.image_size, c)), frame, c);
  for (size_t i = 0; i < r.best.size(); ++i)
    RecordProperty("car_" + std::to_string(i + 1) + "_iou", std::to_string(r.best[i]));
  ASSERT_GE(r.best.size(), 4u);
  EXPECT_EQ(r.recovered, static_cast<int>(r.best.size()));
}

// The two-stage CPU model overfits the same frame: the refined boxes recover every car at 3D IoU 0.7, the RoI head
// takes time, and --first-stage-only gives the dense head's own boxes (other scores, no RoI head time).
TEST(Learning, TwoStageOverfitsOneRealFrame) {
  VOXELD_REQUIRE_KITTI();
  set_compute_threads(2);
  const DetectorConfig c = overfit_config("cpu_default_roi");
  testing::TempDir dir;
  const std::string checkpoint = train_on_frame_8(c, dir);
  const std::string csv = text::read_file(dir.file("run/losses.csv"));
  EXPECT_NE(csv.find("roi_confidence,roi_regression"), std::string::npos);

  auto detector = Detector::load(checkpoint);
  const KittiFrame frame = KittiIndex::open(dir.file("kitti")).load("000008");
  const PointCloud points = crop_points(frame.points, frame.calib, frame.image_size, c);
  StageTimes two_times, one_times;
  const auto refined = detector->detect(points, &two_times);
  DetectOptions first_only;
  first_only.first_stage_only = true;
  const auto proposals = detector->detect(points, &one_times, first_only);
  EXPECT_GT(two_times.roi_head, 0);
  EXPECT_EQ(one_times.roi_head, 0);
  ASSERT_FALSE(proposals.empty());
  const CarRecovery two = recovery_of(refined, frame, c), one = recovery_of(proposals, frame, c);
  ASSERT_GE(two.best.size(), 4u);
  RecordProperty("mean_refined_iou", std::to_string(two.mean()));
  RecordProperty("mean_first_stage_iou", std::to_string(one.mean()));
  std::printf("two-stage overfit: mean best 3D IoU %.3f refined, %.3f first stage alone, over %zu cars\n", two.mean(),
              one.mean(), two.best.size());
  EXPECT_EQ(two.recovered, static_cast<int>(two.best.size()));
  // The refined boxes are the RoI head's: scored by its confidence, not by the dense head.
  bool differs = refined.size() != proposals.size();
  for (size_t i = 0; !differs && i < refined.size(); ++i) differs = refined[i].score != proposals[i].score;
  EXPECT_TRUE(differs);
  // Saved and loaded, the two-stage model answers the same.
  detector->save(dir.file("again.ckpt"), {});
  const auto again = Detector::load(dir.file("again.ckpt"))->detect(points);
  ASSERT_EQ(again.size(), refined.size());
  for (size_t i = 0; i < again.size(); ++i) EXPECT_FLOAT_EQ(again[i].score, refined[i].score);
}

// Training is a function of its seed at a given thread count: two runs of the same config (augmented, two stages,
// point features, batch 2) write the same losses, to the last digit, and the same weights' detections.
TEST(Learning, TrainingRepeatsExactlyWithItsSeed) {
  VOXELD_REQUIRE_KITTI();
  set_compute_threads(2);
  DetectorConfig c = load_config("cpu_default_roi");
  c.roi_stages = 2;
  c.roi_point_features = true;
  c.batch_size = 2;
  c.epochs = 10;
  testing::TempDir first, second;
  const auto a = Detector::load(train_on_frames(c, first, {"000008", "000045"}));
  const auto b = Detector::load(train_on_frames(c, second, {"000008", "000045"}));
  const std::string losses = text::read_file(first.file("run/losses.csv"));
  EXPECT_GE(std::count(losses.begin(), losses.end(), '\n'), 3);  // the header and two reports at least
  EXPECT_EQ(losses, text::read_file(second.file("run/losses.csv")));
  const KittiFrame frame = KittiIndex::open(first.file("kitti")).load("000008");
  const PointCloud points = crop_points(frame.points, frame.calib, frame.image_size, c);
  const auto da = a->detect(points), db = b->detect(points);
  ASSERT_EQ(da.size(), db.size());
  for (size_t i = 0; i < da.size(); ++i) EXPECT_EQ(da[i].score, db[i].score);
}

// A cascade of two RoI heads (issue 46) overfits two real frames: every car of both (50 points or more, in range)
// found at 3D IoU 0.7 by the last stage's boxes, scored by the stages' mean confidence; saved and loaded, the
// cascade answers the same. (Three stages, 200 epochs: 9 of 9 cars, mean best IoU 0.954.)
TEST(Learning, CascadeOverfitsTwoRealFrames) {
  VOXELD_REQUIRE_KITTI();
  set_compute_threads(2);
  DetectorConfig c = overfit_config("cpu_default_roi");
  c.roi_stages = 2;
  c.batch_size = 2;
  c.epochs = 160;
  testing::TempDir dir;
  const std::string checkpoint = train_on_frames(c, dir, {"000008", "000045"});
  auto detector = Detector::load(checkpoint);
  ASSERT_EQ(detector->config().roi_stages, 2);
  const KittiIndex index = KittiIndex::open(dir.file("kitti"));
  CarRecovery all;
  for (const char* id : {"000008", "000045"}) {
    const KittiFrame frame = index.load(id);
    const PointCloud points = crop_points(frame.points, frame.calib, frame.image_size, c);
    const auto dets = detector->detect(points);
    const CarRecovery r = recovery_of(dets, frame, c);
    all.best.insert(all.best.end(), r.best.begin(), r.best.end());
    all.recovered += r.recovered;
    detector->save(dir.file("again.ckpt"), {});
    const auto again = Detector::load(dir.file("again.ckpt"))->detect(points);
    ASSERT_EQ(again.size(), dets.size());
    for (size_t i = 0; i < again.size(); ++i) EXPECT_FLOAT_EQ(again[i].score, dets[i].score);
  }
  ASSERT_GE(all.best.size(), 6u);
  std::printf("cascade overfit: %d of %zu cars at 3D IoU 0.7, mean best IoU %.3f\n", all.recovered, all.best.size(),
              all.mean());
  EXPECT_EQ(all.recovered, static_cast<int>(all.best.size()));
}

// Distillation carries what the teacher knows: a student trained on frame 8 with its labels emptied, every anchor a
// negative, finds the frame's cars through the teacher's soft targets alone. Read from the dense head (first stage
// only: its scores are what the teacher's probabilities taught; its boxes are untrained without positives, so found
// is a box scoring >= 0.5 within 2 m of a car's centre). Without the teacher the same run finds none.
TEST(Learning, DistilledStudentFindsCarsThroughItsTeacherAlone) {
  VOXELD_REQUIRE_KITTI();
  set_compute_threads(2);
  DetectorConfig c = overfit_config("cpu_default_roi");
  c.epochs = 60;
  testing::TempDir teacher_dir;
  const std::string teacher = train_on_frame_8(c, teacher_dir);
  const KittiFrame frame = KittiIndex::open(teacher_dir.file("kitti")).load("000008");
  const PointCloud points = crop_points(frame.points, frame.calib, frame.image_size, c);
  DetectOptions first_stage;
  first_stage.first_stage_only = true;
  auto found = [&](const std::string& checkpoint) {
    const std::vector<Detection> dets = Detector::load(checkpoint)->detect(points, nullptr, first_stage);
    int n = 0;
    for (const GroundTruth& g : ground_truth_of(frame.labels, *frame.calib, c)) {
      if (g.class_index != 0 || count_points_in_box(g.box, frame.points) < 50) continue;
      bool hit = false;
      for (const Detection& d : dets) hit |= d.score >= 0.5 && std::hypot(d.box.x - g.box.x, d.box.y - g.box.y) < 2;
      n += hit;
    }
    return n;
  };
  const int by_teacher = found(teacher);
  ASSERT_GE(by_teacher, 4) << "the teacher itself has not learnt the frame";
  DetectorConfig student = c;
  student.distill_alpha = 0.9;
  testing::TempDir distilled_dir, plain_dir;
  TrainOptions o = options_on_frames(student, distilled_dir, {"000008"}, {"000008"});
  o.teacher = teacher;
  const int distilled = found(train_detector(o).checkpoint);
  const int plain = found(train_detector(options_on_frames(c, plain_dir, {"000008"}, {"000008"})).checkpoint);
  std::printf("distillation: the teacher finds %d cars, the student without labels %d with it, %d without\n",
              by_teacher, distilled, plain);
  EXPECT_GE(distilled, by_teacher - 1);
  EXPECT_EQ(plain, 0);
}

// The teacher reads the student's batch through its inference plan: its scores are its modules' (the dense head's
// probabilities, its RoI head's confidence on the student's RoIs), and the RoI head's confidence loss takes
// (1 - alpha) x the IoU-guided target + alpha x that confidence. Untrained weights of two seeds on a real frame.
TEST(Distillation, TheTeacherScoresAsItsModulesAndBlendsIntoTheRoiTargets) {
  VOXELD_REQUIRE_KITTI();
  set_compute_threads(2);
  const DetectorConfig c = load_config("cpu_default_roi");
  DetectorConfig student_config = c;
  student_config.distill_alpha = 0.4;
  Detector teacher_model(c, 3), student_model(student_config, 5);
  auto& t = teacher_model.impl();
  auto& s = student_model.impl();
  t.network->eval();
  s.network->eval();  // no dropout: the loss below is a function of the weights
  const KittiFrame frame = KittiIndex::open(testing::kitti_dir()).load("000008");
  const PointCloud points = crop_points(frame.points, frame.calib, frame.image_size, c);
  const net::VoxelBatch batch = net::make_voxel_batch({t.voxelizer.voxelize(points, false, 0)}, c);
  net::Teacher teacher;
  teacher.models = {t.network.get()};
  teacher.observe(batch);
  ASSERT_EQ(teacher.plans.size(), 1u);
  EXPECT_NE(teacher.plans[0], nullptr);  // float32 on the CPU: the plan runs
  torch::NoGradGuard no_grad;
  const net::FirstStageOutput reference = t.network->forward(batch);
  EXPECT_LT((torch::sigmoid(reference.head.cls) - teacher.scores).abs().max().item<double>(), 1e-4);

  // RoIs: the frame's cars, each also shifted by 0.5 m and 1.5 m, so the targets span the confidence ramp.
  std::vector<GroundTruth> gt = ground_truth_of(frame.labels, *frame.calib, c);
  std::vector<Box3D> cars, rois;
  for (const GroundTruth& g : gt) {
    if (g.class_index != 0) continue;
    cars.push_back(g.box);
    for (double dx : {0.0, 0.5, 1.5}) {
      Box3D r = g.box;
      r.x += dx;
      rois.push_back(r);
    }
  }
  ASSERT_GE(cars.size(), 3u);
  const net::RoiBatch roi = net::roi_batch_of({rois});
  const auto taught = teacher.roi_confidence(roi.rois, roi.batch);
  const auto modules = torch::sigmoid(t.network->second_stage(reference, roi.rois, roi.batch, 0).confidence);
  EXPECT_LT((taught - modules).abs().max().item<double>(), 1e-4);

  RoiSampling sampling;
  const std::vector<RoiTarget> targets = roi_targets_of(rois, cars, sampling);
  const net::FirstStageOutput student_first = s.network->forward(batch);
  net::FrameBoxes frame_boxes;
  frame_boxes.objects = cars;
  const net::RoiLosses with =
      net::second_stage_losses(*s.network, student_first, {targets}, {frame_boxes}, {}, &teacher);
  const net::RoiLosses without = net::second_stage_losses(*s.network, student_first, {targets}, {frame_boxes});
  const auto logits = s.network->second_stage(student_first, roi.rois, roi.batch, 0).confidence;
  double expected = 0, plain = 0;
  for (size_t i = 0; i < targets.size(); ++i) {
    const double logit = logits[static_cast<int64_t>(i)].item<double>();
    const double p = taught[static_cast<int64_t>(i)].item<double>();
    expected += bce(logit, 0.6 * targets[i].confidence + 0.4 * p);
    plain += bce(logit, targets[i].confidence);
  }
  EXPECT_NEAR(with.confidence, expected / targets.size(), 1e-5);
  EXPECT_NEAR(without.confidence, plain / targets.size(), 1e-5);
  EXPECT_GT(std::abs(with.confidence - without.confidence), 1e-3);  // the blend is visible
  EXPECT_NEAR(with.regression, without.regression, 1e-6);           // boxes keep their labels' targets
}

// A teacher must read the student's grid: another voxel size is refused before any data loads, and so are a teacher
// without distill_alpha and distill_alpha without a teacher.
TEST(Distillation, ATeacherOfAnotherGridOrWithoutItsShareIsRefused) {
  testing::TempDir dir;
  DetectorConfig other = load_config("cpu_default");
  other.voxel_size = {0.4, 0.4, 0.4};
  Detector(other, 1).save(dir.file("other.ckpt"), {});
  Detector(load_config("cpu_default"), 1).save(dir.file("same.ckpt"), {});
  TrainOptions o;
  o.config = load_config("cpu_default");
  o.train = {{dir.file("absent"), "all", 0}};
  o.out_dir = dir.file("run");
  auto refused = [&](const std::string& teacher, double alpha, const std::string& needle) {
    o.teacher = teacher;
    o.config.distill_alpha = alpha;
    try {
      train_detector(o);
      ADD_FAILURE() << "taken: teacher '" << teacher << "', distill_alpha " << alpha;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  refused(dir.file("other.ckpt"), 0.5, "voxel grid or anchors");
  refused("", 0.5, "needs --teacher");
  refused(dir.file("same.ckpt"), 0, "needs distill_alpha");
}

}  // namespace
}  // namespace voxeld

namespace voxeld {
namespace {

std::string zoo_dir() {
  return std::string(VOXELD_SOURCE_DIR) + "/model/zoo";
}

// One forward pass over several clouds (the server's --max-batch) detects what each cloud alone does.
// --device: cpu is the default and detects as before; other names are clear errors; cuda is one where this
// LibTorch has no CUDA (Debian's CPU build: the only case this machine can test).
TEST(Device, CpuDetectsAsTheDefaultAndOtherDevicesAreClearErrors) {
  set_compute_threads(2);
  auto detector = Detector::load(zoo_dir() + "/cpu_default_roi.ckpt");
  EXPECT_EQ(detector->device(), "cpu");
  const sim::SynthFrame frame = sim::generate_frame(41, 0, false);
  const PointCloud cloud =
      crop_points(frame.points, sim::kitti_calibration(), sim::kitti_image_size(), detector->config());
  const auto before = detector->detect(cloud);
  detector->set_device("cpu");
  const auto after = detector->detect(cloud);
  ASSERT_EQ(before.size(), after.size());
  ASSERT_GT(before.size(), 0u);
  for (size_t i = 0; i < before.size(); ++i) EXPECT_FLOAT_EQ(before[i].score, after[i].score);
  EXPECT_VOXELD_ERROR(detector->set_device("gpu"), "--device 'gpu': expected cpu, cuda or cuda:N");
  EXPECT_VOXELD_ERROR(detector->set_device("cuda:x"), "expected cuda:N");
  EXPECT_VOXELD_ERROR(detector->set_device("cuda:"), "expected cuda:N");
  if (!torch::cuda::is_available()) {
    EXPECT_VOXELD_ERROR(detector->set_device("cuda"), "--device cuda: this voxeld's LibTorch has no CUDA");
    EXPECT_VOXELD_ERROR(Detector::check_device("cuda:1"), "has no CUDA");
    EXPECT_EQ(detector->device(), "cpu");  // a refused device changes nothing
    EXPECT_EQ(detector->detect(cloud).size(), before.size());
  }
}

TEST(Zoo, ABatchDetectsWhatEachCloudAloneDoes) {
  set_compute_threads(2);
  // One stage, and two (the RoI head pools each frame's proposals from its own frame's voxels; the middle cloud
  // asks for the first stage alone).
  for (const std::string name : {"cpu_default", "cpu_default_roi"}) {
    auto detector = Detector::load(zoo_dir() + "/" + name + ".ckpt");
    std::vector<PointCloud> clouds;
    for (int i = 0; i < 3; ++i) {
      const sim::SynthFrame frame = sim::generate_frame(40 + i, 0, false);
      clouds.push_back(
          crop_points(frame.points, sim::kitti_calibration(), sim::kitti_image_size(), detector->config()));
    }
    std::vector<const PointCloud*> pointers = {&clouds[0], &clouds[1], &clouds[2]};
    std::vector<DetectOptions> options(3);
    options[1].first_stage_only = true;
    options[2].score_threshold = 0.5;  // each cloud keeps its own options
    const auto batch = detector->detect_batch(pointers, options);
    ASSERT_EQ(batch.size(), 3u);
    size_t total = 0;
    for (size_t i = 0; i < 3; ++i) {
      const auto alone = detector->detect(clouds[i], nullptr, options[i]);
      ASSERT_EQ(batch[i].size(), alone.size()) << name << " cloud " << i;
      total += alone.size();
      for (size_t k = 0; k < alone.size(); ++k) {
        EXPECT_NEAR(batch[i][k].score, alone[k].score, 1e-4) << name;
        EXPECT_NEAR(batch[i][k].box.x, alone[k].box.x, 1e-3) << name;
        EXPECT_NEAR(batch[i][k].box.heading, alone[k].box.heading, 1e-3) << name;
      }
    }
    EXPECT_GT(total, 3u) << name;  // the frames have cars the model finds
    for (const Detection& d : batch[2]) EXPECT_GE(d.score, 0.5) << name;
  }
}

// A cloud with no point in the detection range (or none at all) has no voxel: no detections, not an error, alone
// and batched beside a real frame.
TEST(Zoo, CloudsWithoutVoxelsDetectNothing) {
  set_compute_threads(2);
  for (const std::string name : {"cpu_default", "cpu_real_roi"}) {
    auto detector = Detector::load(zoo_dir() + "/" + name + ".ckpt");
    const PointCloud none(0, 4);
    PointCloud far(1, 4);
    far << 500, 500, 3, 0.5;
    EXPECT_TRUE(detector->detect(none).empty()) << name;
    EXPECT_TRUE(detector->detect(far).empty()) << name;
    const sim::SynthFrame frame = sim::generate_frame(41, 0, false);
    const PointCloud real =
        crop_points(frame.points, sim::kitti_calibration(), sim::kitti_image_size(), detector->config());
    const auto batch = detector->detect_batch({&far, &real}, std::vector<DetectOptions>(2));
    EXPECT_TRUE(batch[0].empty()) << name;
    EXPECT_EQ(batch[1].size(), detector->detect(real).size()) << name;
  }
}

// Two models as one (Detector::ensemble): a model beside itself detects what it does alone (every box found twice
// keeps its box and score); two models detect what each alone finds at half the threshold, fused; both survive a
// checkpoint (format version 2); models of other classes, or an ensemble inside one, are refused.
TEST(Ensemble, DetectsTheFusedBoxesOfItsTwoModelsAndRoundTrips) {
  set_compute_threads(2);
  testing::TempDir dir;
  const std::string roi = zoo_dir() + "/cpu_default_roi.ckpt", real = zoo_dir() + "/cpu_real_roi.ckpt";
  const sim::SynthFrame frame = sim::generate_frame(41, 0, false);
  auto single = Detector::load(roi);
  const PointCloud cloud =
      crop_points(frame.points, sim::kitti_calibration(), sim::kitti_image_size(), single->config());
  const auto alone = single->detect(cloud);
  ASSERT_GT(alone.size(), 2u);

  auto twice = Detector::ensemble(Detector::load(roi), Detector::load(roi));
  EXPECT_EQ(twice->ensemble_size(), 2);
  EXPECT_EQ(twice->parameter_count(), 2 * single->parameter_count());
  const auto same = twice->detect(cloud);
  ASSERT_EQ(same.size(), alone.size());
  for (size_t i = 0; i < alone.size(); ++i) {
    EXPECT_NEAR(same[i].score, alone[i].score, 1e-6);
    EXPECT_NEAR(same[i].box.x, alone[i].box.x, 1e-6);
    EXPECT_NEAR(same[i].box.heading, alone[i].box.heading, 1e-6);
  }

  auto pair = Detector::ensemble(Detector::load(roi), Detector::load(real));
  DetectOptions half;
  half.score_threshold = pair->config().score_threshold / 2;
  std::vector<ScoredBox> a, b;
  for (const Detection& d : Detector::load(roi)->detect(cloud, nullptr, half)) a.push_back(scored_box_of(d));
  for (const Detection& d : Detector::load(real)->detect(cloud, nullptr, half)) b.push_back(scored_box_of(d));
  std::vector<ScoredBox> expected;
  for (const ScoredBox& f : fuse_two_views(a, b, 0.5))
    if (f.score >= pair->config().score_threshold) expected.push_back(f);
  StageTimes times;
  const auto fused = pair->detect(cloud, &times);
  ASSERT_EQ(fused.size(), expected.size());
  ASSERT_GT(fused.size(), 0u);
  for (size_t i = 0; i < fused.size(); ++i) {
    EXPECT_NEAR(fused[i].score, expected[i].score, 1e-5);
    EXPECT_NEAR(fused[i].box.y, expected[i].box.y, 1e-4);
  }
  EXPECT_GT(times.roi_head, 0);

  // float16 like the zoo's files: both models in one file, read back as the ensemble.
  pair->save(dir.file("pair.ckpt"), {8, 100, "two"}, true);
  CheckpointMeta meta;
  auto back = Detector::load(dir.file("pair.ckpt"), &meta);
  EXPECT_EQ(back->ensemble_size(), 2);
  EXPECT_EQ(meta.notes, "two");
  const auto again = back->detect(cloud);
  ASSERT_EQ(again.size(), fused.size());
  for (size_t i = 0; i < fused.size(); ++i) EXPECT_NEAR(again[i].score, fused[i].score, 2e-2);
  // A surround sector's detector keeps both models.
  EXPECT_EQ(back->with_point_range({0, -51.2, -3, 51.2, 0, 1})->ensemble_size(), 2);

  // The first model by reference (the zoo's pair shares cpu_real_roi.ckpt): read from beside the pair, the same
  // detections; refused once that file is gone or another, or where it lies elsewhere.
  std::filesystem::copy_file(roi, dir.file("first.ckpt"));
  auto shared = Detector::ensemble(Detector::load(dir.file("first.ckpt")), Detector::load(real));
  shared->save(dir.file("shared.ckpt"), {8, 100, "two"}, true, dir.file("first.ckpt"));
  EXPECT_LT(std::filesystem::file_size(dir.file("shared.ckpt")), std::filesystem::file_size(dir.file("pair.ckpt")));
  const auto by_reference = Detector::load(dir.file("shared.ckpt"))->detect(cloud);
  ASSERT_EQ(by_reference.size(), again.size());
  for (size_t i = 0; i < again.size(); ++i) EXPECT_NEAR(by_reference[i].score, again[i].score, 1e-2);
  EXPECT_VOXELD_ERROR(shared->save(dir.file("sub/shared.ckpt"), {}, true, dir.file("first.ckpt")), "must lie in");
  std::filesystem::copy_file(real, dir.file("first.ckpt"), std::filesystem::copy_options::overwrite_existing);
  EXPECT_VOXELD_ERROR(Detector::load(dir.file("shared.ckpt")), "first.ckpt beside it is not the file it was made");
  std::filesystem::remove(dir.file("first.ckpt"));
  EXPECT_VOXELD_ERROR(Detector::load(dir.file("shared.ckpt")), "first.ckpt beside it, which is missing");

  EXPECT_VOXELD_ERROR(Detector::ensemble(Detector::load(roi), Detector::load(zoo_dir() + "/cpu_three_class_roi.ckpt")),
                      "must detect the same classes");
  EXPECT_VOXELD_ERROR(Detector::ensemble(std::move(back), Detector::load(roi)), "one of these is an ensemble");
}

// The built-in configs are the committed models' own (cpu_default_roi is written as overrides of cpu_default).
TEST(Zoo, CommittedModelsCarryTheirBuiltinConfig) {
  for (const std::string name : {"cpu_default", "cpu_default_roi", "cpu_real_roi", "cpu_three_class_roi"}) {
    EXPECT_EQ(format_config(Detector::load(zoo_dir() + "/" + name + ".ckpt")->config()),
              format_config(load_config(name)))
        << name;
  }
  // The served default is two cpu_real_roi models as one.
  const auto pair = Detector::load(zoo_dir() + "/cpu_real_roi_pair.ckpt");
  EXPECT_EQ(pair->ensemble_size(), 2);
  EXPECT_EQ(format_config(pair->config()), format_config(load_config("cpu_real_roi")));
}

// The committed models still score what their cards say on the cards' fixed SynthKITTI set: Car, and each other
// class the card has a figure for (pedestrian_3d_ap40_moderate, ...).
TEST(Zoo, CommittedModelsMatchTheirCards) {
  for (const std::string name :
       {"cpu_default", "cpu_default_roi", "cpu_real_roi", "cpu_real_roi_pair", "cpu_three_class_roi"}) {
    const std::string card = zoo_dir() + "/" + name + ".metrics";
    ASSERT_TRUE(std::filesystem::exists(card)) << card;
    std::map<std::string, double> expected;
    for (auto line : text::split_lines(text::read_file(card))) {
      const auto t = text::split_whitespace(line);
      if (t.size() == 3 && t[1] == "=")
        expected[std::string(t[0])] = text::parse_double(t[2], card, 0, std::string(t[0]));
    }
    set_compute_threads(2);
    auto detector = Detector::load(zoo_dir() + "/" + name + ".ckpt");
    testing::TempDir dir;
    sim::SynthOptions synth;
    synth.out_dir = dir.file("synth");
    synth.frames = static_cast<int>(expected.at("synth_eval_frames"));
    synth.seed = static_cast<uint64_t>(expected.at("synth_eval_seed"));
    synth.images = false;
    sim::write_dataset(synth);
    const Validation v = validate_detector(*detector, {{dir.file("synth"), "trainval", 0}});
    const auto& car = v.result.classes.at(0);
    ASSERT_EQ(car.thresholds.name, "Car");
    const double ap3d = car.curves[static_cast<size_t>(eval::Metric::ThreeD)][1].ap40;
    const double apbev = car.curves[static_cast<size_t>(eval::Metric::Bev)][1].ap40;
    RecordProperty(name + "_car_3d_ap40_moderate", std::to_string(ap3d));
    EXPECT_NEAR(ap3d, expected.at("car_3d_ap40_moderate"), 1.0) << name;
    EXPECT_NEAR(apbev, expected.at("car_bev_ap40_moderate"), 1.0) << name;
    for (const auto& cls : v.result.classes) {
      std::string key = cls.thresholds.name + "_3d_ap40_moderate";
      key[0] = static_cast<char>(std::tolower(key[0]));
      if (cls.thresholds.name == "Car" || !expected.count(key)) continue;
      const double ap = cls.curves[static_cast<size_t>(eval::Metric::ThreeD)][1].ap40;
      RecordProperty(name + "_" + key, std::to_string(ap));
      EXPECT_NEAR(ap, expected.at(key), 1.0) << name << " " << cls.thresholds.name;
    }
  }
}

}  // namespace
}  // namespace voxeld

namespace voxeld {
namespace {

// The early-stopping rule (TrainOptions::early_stop) on validation histories: the best 3D AP40 of the last
// `patience` validations against the best before them.
std::vector<EpochRecord> validations(const std::vector<double>& ap) {
  std::vector<EpochRecord> out;
  for (size_t i = 0; i < ap.size(); ++i) {
    EpochRecord e;
    e.epoch = static_cast<int>(i) + 1;
    e.validated = ap[i] >= 0;  // -1: an epoch without validation
    e.car_3d_ap40_moderate = std::max(0.0, ap[i]);
    out.push_back(e);
  }
  return out;
}

TEST(EarlyStop, StopsOnlyWhenTheLastValidationsGainLessThanTheDelta) {
  const EarlyStop rule{3, 1.0};
  EXPECT_FALSE(plateaued(validations({10, 20, 30}), rule));           // too few validations to judge
  EXPECT_FALSE(plateaued(validations({10, 20, 30, 30.5}), rule));     // the last 3 gained 20.5 over the first
  EXPECT_TRUE(plateaued(validations({30, 30.2, 30.5, 30.9}), rule));  // gained 0.9
  EXPECT_FALSE(plateaued(validations({30, 30.2, 30.5, 31}), rule));   // exactly the delta counts as a gain
  EXPECT_TRUE(plateaued(validations({10, 30, 29, 28, 30.9}), rule));  // best 30 not beaten by 1 in the last 3
  EXPECT_FALSE(plateaued(validations({10, 30, 29, 28, 31}), rule));   // exactly the delta counts as a gain
  EXPECT_TRUE(plateaued(validations({30, 10, 10, 10}), rule));        // a fall is no gain
  // Epochs without a validation do not count; a run that has learnt nothing yet goes on.
  EXPECT_FALSE(plateaued(validations({10, -1, 10, -1, 10}), rule));
  EXPECT_TRUE(plateaued(validations({10, -1, 10, -1, 10, 10}), rule));
  EXPECT_FALSE(plateaued(validations({0, 0, 0, 0, 0}), rule));
  EXPECT_FALSE(plateaued(validations({10, 10, 10, 10, 10}), EarlyStop{0, 1.0}));  // off
  EXPECT_FALSE(plateaued(validations({10, 10}), EarlyStop{1, 0.0}));  // delta 0: an equal AP gains the delta
  EXPECT_TRUE(plateaued(validations({10, 9.99}), EarlyStop{1, 0.0}));
  // Not before min_epochs (the trainer's first_stoppable_epoch).
  EXPECT_FALSE(plateaued(validations({10, 5, 5, 5}), EarlyStop{3, 1.0, 5}));
  EXPECT_TRUE(plateaued(validations({10, 5, 5, 5, 5}), EarlyStop{3, 1.0, 5}));
}

// Early stopping waits until the learning rate has fallen: one-cycle's below a quarter of its peak, SGD's decayed.
TEST(EarlyStop, WaitsForTheLearningRateToFall) {
  DetectorConfig c = load_config("cpu_default");  // AdamW one-cycle
  for (const auto& [epochs, first] : std::vector<std::pair<int, int>>{{10, 8}, {15, 12}, {5, 4}, {4, 4}, {1, 1}}) {
    c.epochs = epochs;
    EXPECT_EQ(first_stoppable_epoch(c), first) << epochs << " epochs";
  }
  c = load_config("kitti_voxelnet");  // SGD, lr x0.1 after epoch 15 of 30
  EXPECT_EQ(first_stoppable_epoch(c), 16);
  c.lr_decay_epoch = 40;  // never decays within the run: no earlier stop
  EXPECT_EQ(first_stoppable_epoch(c), 0);
}

}  // namespace
}  // namespace voxeld
