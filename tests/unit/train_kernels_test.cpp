// The fused training kernels (net/train_kernels.h) against the autograd modules they replace (the reference): the
// sparse convolution and Voxel RoI pooling alone on random volumes, then every parameter's gradient of whole
// networks on real KITTI frames (both stages, the first stage alone, sparse and dense middles), then 50 training
// steps of `voxeld train`'s loop from the same start and seed through each path.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "detector/sample.h"
#include "kitti/dataset.h"
#include "net/stages.h"
#include "net/train_kernels.h"
#include "net/trainer.h"
#include "sim/synth_kitti.h"
#include "support/sparse_volume_support.h"
#include "support/test_support.h"
#include "support/train_checks.h"

namespace voxeld::net {
namespace {

// The bar, per tensor: the largest difference within 1e-4 of the reference's largest magnitude, plus 1e-6.
// (Element by element it cannot hold in float32: a weight gradient of magnitude 60 summed over thousands of pairs
// is itself only good to ~2e-5, so its elements near zero differ by more than 1e-4 of themselves.) Returns the
// difference as a multiple of the bar (<= 1 passes).
double expect_close(const torch::Tensor& fast, const torch::Tensor& reference, const std::string& what,
                    double rtol = 1e-4, double atol = 1e-6) {
  EXPECT_EQ(fast.sizes(), reference.sizes()) << what;
  if (fast.sizes() != reference.sizes()) return 1e9;
  const auto a = fast.to(torch::kDouble), b = reference.to(torch::kDouble);
  const double scale = b.numel() == 0 ? 0.0 : b.abs().max().item<double>();
  const double diff = a.numel() == 0 ? 0.0 : (a - b).abs().max().item<double>();
  const double excess = diff / (atol + rtol * scale);
  EXPECT_LE(excess, 1.0) << what << ": max |diff| " << diff << " against max |reference| " << scale;
  return excess;
}

TEST(SparseConvTrain, ForwardAndGradientsEqualTheReference) {
  for (const int64_t cin : {16, 32, 7}) {
    for (const int64_t cout : {16, 32, 24}) {
      for (const bool strided : {false, true}) {
        const SparseVolume v = random_volume({6, 14, 12}, 2, cin, 0.25, 5 + static_cast<uint64_t>(cin));
        const Rulebook rb = strided ? strided_rulebook(v.indices, v.shape, {3, 3, 3}, {2, 1, 1}, {1, 1, 1})
                                    : submanifold_rulebook(v.indices, v.shape, {3, 3, 3});
        torch::manual_seed(9);
        const auto w0 = torch::randn({27, cin, cout}) * 0.1;
        const auto upstream = torch::randn({rb.num_out, cout});
        const std::string what = (strided ? "strided" : "submanifold") + std::string(" ") + std::to_string(cin) +
                                 " -> " + std::to_string(cout);
        std::vector<torch::Tensor> results;
        for (const bool fused : {false, true}) {
          auto x = v.features.clone().requires_grad_(true);
          auto w = w0.clone().requires_grad_(true);
          const auto y = fused ? sparse_conv_train(x, w, rb) : sparse_conv(x, w, rb);
          (y * upstream).sum().backward();
          results.insert(results.end(), {y.detach(), x.grad(), w.grad()});
        }
        expect_close(results[3], results[0], what + ": output");
        expect_close(results[4], results[1], what + ": input gradient");
        expect_close(results[5], results[2], what + ": weight gradient");
      }
    }
  }
}

TEST(SparseConvTrain, TheInverseRulebookTurnsEveryPairAround) {
  const SparseVolume v = random_volume({5, 9, 8}, 2, 4, 0.3, 3);
  const Rulebook rb = strided_rulebook(v.indices, v.shape, {3, 3, 3}, {2, 2, 2}, {1, 1, 1});
  const auto inverse = inverse_neighbours(rb.neighbours, v.features.size(0));
  const auto nb = rb.neighbours.accessor<int64_t, 2>();
  const auto inv = inverse.accessor<int64_t, 2>();
  int64_t pairs = 0, inverse_pairs = 0;
  for (int64_t o = 0; o < nb.size(0); ++o)
    for (int64_t k = 0; k < nb.size(1); ++k)
      if (nb[o][k] >= 0) {
        ++pairs;
        EXPECT_EQ(inv[nb[o][k]][k], o);
      }
  for (int64_t i = 0; i < inv.size(0); ++i)
    for (int64_t k = 0; k < inv.size(1); ++k) inverse_pairs += inv[i][k] >= 0;
  EXPECT_GT(pairs, 100);
  EXPECT_EQ(inverse_pairs, pairs);
  // A rulebook that reads one input twice at one offset is not a convolution's.
  auto twice = rb.neighbours.clone();
  twice[1][0] = twice[0][0] = 0;
  EXPECT_THROW(inverse_neighbours(twice, v.features.size(0)), std::exception);
}

TEST(RoiPoolTrain, ForwardAndGradientsEqualTheReference) {
  for (const int64_t width : {16, 32}) {
    const int64_t channels = 16;
    const SparseVolume volume = random_volume({8, 24, 24}, 2, channels, 0.2, 21);
    RoiPoolParams p;
    p.grid = 4;
    p.query_range = 2;
    p.max_neighbours = 16;
    p.voxel_size = {0.4, 0.4, 0.5};
    p.origin = {0, -4.8, -3};
    // RoIs over the grid (9.6 x 9.6 x 4 m), some past its edge.
    std::mt19937_64 rng(4);
    std::uniform_real_distribution<double> u(0, 1);
    std::vector<float> boxes;
    std::vector<int64_t> frames;
    for (int i = 0; i < 24; ++i) {
      boxes.insert(boxes.end(), {static_cast<float>(u(rng) * 10), static_cast<float>(u(rng) * 10 - 5),
                                 static_cast<float>(u(rng) * 3 - 2.5), static_cast<float>(3 + u(rng)),
                                 static_cast<float>(1.5 + u(rng) * 0.5), static_cast<float>(1.4 + u(rng) * 0.3),
                                 static_cast<float>(u(rng) * 6.28)});
      frames.push_back(i % 2);
    }
    const auto rois = torch::from_blob(boxes.data(), {24, 7}, torch::kFloat32).clone();
    const auto batch = torch::from_blob(frames.data(), {24}, torch::kInt64).clone();
    const RoiPoolQuery q = roi_grid_query(volume, rois, batch, p);
    torch::manual_seed(2);
    torch::nn::Sequential mlp(torch::nn::Linear(3 + channels, width), torch::nn::ReLU(),
                              torch::nn::Linear(width, width), torch::nn::ReLU());
    const auto upstream = torch::randn({24, p.grid * p.grid * p.grid, width});
    std::vector<torch::Tensor> results;
    for (const bool fused : {false, true}) {
      mlp->zero_grad();
      auto f = volume.features.clone().requires_grad_(true);
      SparseVolume v = volume;
      v.features = f;
      torch::Tensor pooled;
      if (fused) {
        const auto& first = mlp->at<torch::nn::LinearImpl>(0);
        const auto& second = mlp->at<torch::nn::LinearImpl>(2);
        const auto voxel_part = torch::addmm(first.bias, f, first.weight.narrow(1, 3, channels).t());
        pooled = roi_pool_train(voxel_part, first.weight.narrow(1, 0, 3), second.weight, second.bias, q)
                     .reshape({24, -1, width});
      } else {
        pooled = roi_pool(
            v, q, p, [&](const torch::Tensor& x) { return mlp->forward(x); }, 24);
      }
      (pooled * upstream).sum().backward();
      results.push_back(pooled.detach());
      results.push_back(f.grad());
      for (const auto& param : mlp->parameters()) results.push_back(param.grad().clone());
    }
    const size_t half = results.size() / 2;
    const std::string names[] = {"output",      "feature gradient", "W1 gradient",
                                 "b1 gradient", "W2 gradient",      "b2 gradient"};
    for (size_t i = 0; i < half; ++i)
      expect_close(results[half + i], results[i], "width " + std::to_string(width) + ": " + names[i]);
    EXPECT_GT(results[0].gt(0).sum().item<int64_t>(), 1000);  // the pooling found voxels
  }
}

// Two real frames as a training batch: the labelled KITTI val frames 0 and 1 of ../shared/kitti.
struct RealBatch {
  std::vector<PointCloud> clouds;
  std::vector<std::vector<GroundTruth>> gt;
};
RealBatch real_batch(const DetectorConfig& c) {
  const KittiIndex index = KittiIndex::open(testing::shared_dir() + "/kitti");
  RealBatch b;
  for (const std::string& id : index.image_set("val")) {
    const KittiFrame frame = index.load(id);
    b.clouds.push_back(crop_points(frame.points, frame.calib, frame.image_size, c));
    b.gt.push_back(ground_truth_of(frame.labels, *frame.calib, c));
    if (b.clouds.size() == 2) break;
  }
  return b;
}

// One training step's loss and every parameter's gradient, through the fused kernels or the reference. With
// first_stage_only the dense head's loss alone. The second stage trains on `rois` where given, else on RoIs sampled
// from this path's proposals, which it returns there: which near-equal proposal makes the cut, or which RoI falls
// on which side of an IoU threshold, turns on the last bits of the first stage's output, and those differ between
// the paths (and between CPUs: the kernels' AVX-512 and AVX2 clones, and LibTorch's own, round differently).
struct StepGradients {
  double loss = 0;
  std::vector<std::pair<std::string, torch::Tensor>> gradients;
};
StepGradients step_gradients(Detector& detector, const RealBatch& batch, bool fused, bool first_stage_only,
                             std::vector<std::vector<RoiTarget>>& rois) {
  auto& impl = detector.impl();
  auto& net = impl.network;
  const torch::ScalarType type = net->parameters().front().scalar_type();  // the inputs follow the weights
  net->train();
  net->set_fused_training(fused);
  // The VFE's points path is checked against float64 above: the padded table's float32 BatchNorm is 2e-2 off.
  if (net->vfe) net->vfe->fused_training = false;
  net->zero_grad();
  torch::manual_seed(17);  // the RoI head's dropout draws the same masks
  std::vector<Voxels> voxels;
  std::vector<AnchorTargets> targets;
  for (size_t i = 0; i < batch.clouds.size(); ++i) {
    voxels.push_back(impl.voxelizer.voxelize(batch.clouds[i], true, i));
    targets.push_back(assign_targets(impl.config, impl.anchors, batch.gt[i]));
  }
  const auto out = net->forward(make_voxel_batch(voxels, impl.config).to(torch::kCPU, type));
  std::vector<sim::Rng> rngs;
  for (size_t i = 0; i < batch.clouds.size(); ++i) rngs.push_back(sim::Rng::stream(1, i));
  Losses l = compute_losses(impl.config, out.head, make_target_batch(targets).to(torch::kCPU, type));
  if (!first_stage_only && impl.config.roi_head) {
    if (rois.empty()) rois = sample_rois(impl.config, impl.anchors, out, class_boxes(batch.gt), rngs);
    l.total = l.total + second_stage_losses(*net, out, rois, class_boxes(batch.gt)).total;
  }
  l.total.backward();
  StepGradients s;
  s.loss = l.total.item<double>();
  for (const auto& p : net->named_parameters())
    if (p.value().grad().defined()) s.gradients.emplace_back(p.key(), p.value().grad().clone());
  return s;
}

// reference_out: where given, the reference's gradients.
void expect_same_gradients(Detector& detector, const RealBatch& batch, bool first_stage_only, const std::string& what,
                           StepGradients* reference_out = nullptr) {
  std::vector<std::vector<RoiTarget>> rois;  // the reference's, then the fused path's too
  const StepGradients reference = step_gradients(detector, batch, false, first_stage_only, rois);
  if (reference_out != nullptr) *reference_out = reference;
  const StepGradients fused = step_gradients(detector, batch, true, first_stage_only, rois);
  EXPECT_NEAR(fused.loss, reference.loss, 1e-5 * std::abs(reference.loss)) << what;
  ASSERT_EQ(fused.gradients.size(), reference.gradients.size()) << what;
  ASSERT_GT(reference.gradients.size(), 10u) << what;
  double worst = 0;
  std::string worst_name;
  for (size_t i = 0; i < reference.gradients.size(); ++i) {
    const double e = expect_close(fused.gradients[i].second, reference.gradients[i].second,
                                  what + ": " + reference.gradients[i].first);
    if (e > worst) worst = e, worst_name = reference.gradients[i].first;
  }
  std::printf("%s: %zu parameters' gradients, the worst (%s) at %.3f x the bar (1e-4 of its largest + 1e-6)\n",
              what.c_str(), reference.gradients.size(), worst_name.c_str(), worst);
}

// The VFE on the real points against the padded table, both against the padded table in float64 (the truth): the
// points path is at least as close. Not against the float32 table alone: LibTorch 1.13's CPU BatchNorm normalises
// the 109k-row table of two real frames 3e-3 away from float64 (its statistics are right), where the points path's
// is 6e-7 away, so the two differ by the reference's own error.
TEST(VfeTrain, RealPointsAreAtLeastAsCloseToFloat64AsThePaddedTable) {
  VOXELD_REQUIRE_KITTI();
  const DetectorConfig c = load_config("cpu_default_roi");
  Detector detector(c, 3);
  const RealBatch batch = real_batch(c);
  auto& impl = detector.impl();
  std::vector<Voxels> voxels;
  for (size_t i = 0; i < batch.clouds.size(); ++i) voxels.push_back(impl.voxelizer.voxelize(batch.clouds[i], true, i));
  VoxelBatch vb = make_voxel_batch(voxels, c);
  auto& vfe = *impl.network->vfe;
  vfe.train();
  const auto buffers = [&] {
    std::vector<torch::Tensor> b;
    for (const auto& t : vfe.buffers()) b.push_back(t.clone());
    return b;
  }();
  torch::manual_seed(1);
  const auto upstream = torch::randn({vb.features.size(0), vfe.out_channels}, torch::kDouble);
  // One pass: the output, every parameter's gradient, every buffer after it (running statistics); buffers reset.
  const auto pass = [&](bool points) {
    vfe.zero_grad();
    for (size_t i = 0; i < buffers.size(); ++i) {
      torch::NoGradGuard no_grad;
      vfe.buffers()[i].copy_(buffers[i]);
    }
    const auto out = points ? vfe.forward_points(vb).voxel_features : vfe.forward(vb).voxel_features;
    (out * upstream.to(out.scalar_type())).sum().backward();
    std::vector<torch::Tensor> r{out.detach().to(torch::kDouble)};
    for (const auto& p : vfe.parameters()) r.push_back(p.grad().to(torch::kDouble));
    for (const auto& b : vfe.buffers()) r.push_back(b.to(torch::kDouble));
    return r;
  };
  const auto table = pass(false), points = pass(true);
  vfe.to(torch::kDouble);
  vb.features = vb.features.to(torch::kDouble), vb.mask = vb.mask.to(torch::kDouble);
  const auto truth = pass(false);
  vfe.to(torch::kFloat32);
  ASSERT_EQ(points.size(), truth.size());
  for (size_t i = 0; i < truth.size(); ++i) {
    const double scale = truth[i].abs().max().item<double>();
    const double table_error = (table[i] - truth[i]).abs().max().item<double>();
    const double points_error = (points[i] - truth[i]).abs().max().item<double>();
    // Within the bar of float64, or no farther than the padded table's float32.
    EXPECT_LE(points_error, std::max(1e-4 * scale + 1e-6, table_error))
        << "VFE tensor " << i << ": points " << points_error << ", table " << table_error << ", scale " << scale;
    if (i == 0)
      std::printf("VFE output against float64: points %.2e, padded table %.2e (largest %.2f)\n", points_error,
                  table_error, scale);
  }
}

std::string zoo(const std::string& name) {
  return std::string(VOXELD_SOURCE_DIR) + "/model/zoo/" + name + ".ckpt";
}

TEST(TrainKernels, ServedModelsGradientsOnRealFramesEqualTheReference) {
  VOXELD_REQUIRE_KITTI();
  set_compute_threads(2);
  auto detector = Detector::load(zoo("cpu_real_roi"));
  const RealBatch batch = real_batch(detector->config());
  // Both stages in float64: with the served weights of session 20, float32 rounding alone tips near-tied choices
  // of the RoI head (its max pooling) between the paths, 8.5x the bar on its point MLPs' gradients, where in
  // float64 every gradient agrees within 1e-3 of the bar. The float32 kernels are checked on their own above.
  detector->impl().network->to(torch::kFloat64);
  expect_same_gradients(*detector, batch, false, "cpu_real_roi, both stages, sparse middle, float64");
  detector->impl().network->to(torch::kFloat32);
  expect_same_gradients(*detector, batch, true, "cpu_real_roi, first stage alone, sparse middle");
}

TEST(TrainKernels, DenseMiddleGradientsOnRealFramesEqualTheReference) {
  VOXELD_REQUIRE_KITTI();
  set_compute_threads(2);
  DetectorConfig c = load_config("cpu_default_roi");
  c.middle = MiddleKind::Conv3d;
  torch::manual_seed(5);
  Detector detector(c, 5);
  const RealBatch batch = real_batch(c);
  expect_same_gradients(detector, batch, false, "cpu_default_roi with the Conv3D middle, both stages");
  expect_same_gradients(detector, batch, true, "cpu_default_roi with the Conv3D middle, first stage alone");
}

// A cascade of two RoI heads with point-level features (issue 46): every stage's gradients, in float64 as the
// served model's, through the fused path equal the reference's; the second stage trains on the boxes the first
// refined, so its RoIs follow from the first stage's.
TEST(TrainKernels, CascadeAndPointFeatureGradientsOnRealFramesEqualTheReference) {
  VOXELD_REQUIRE_KITTI();
  set_compute_threads(2);
  DetectorConfig c = load_config("cpu_default_roi");
  c.roi_stages = 2;
  c.roi_point_features = true;
  torch::manual_seed(7);
  Detector detector(c, 7);
  ASSERT_EQ(detector.impl().network->roi_stage_count(), 2u);
  detector.impl().network->to(torch::kFloat64);
  StepGradients reference;
  expect_same_gradients(detector, real_batch(c), false, "cpu_default_roi with 2 RoI stages and point features, float64",
                        &reference);
  size_t cascade = 0;
  for (const auto& g : reference.gradients) cascade += g.first.rfind("roi_cascade.", 0) == 0;
  EXPECT_GE(cascade, 10u);  // the second stage's point MLPs, shared layers and outputs have gradients
}

// The first 11 steps of the 50-step run, reference and fused path from the same start (support/train_checks.h);
// the benchmarks run all 50 (tests/bench/long_checks.cpp).
constexpr size_t kSteps = 11;

// In float64: every step's loss within 1e-3 of the reference's. The fused path runs its own kernels (their float64
// instances: the same code as float32's, not cloned), its own backward passes, rulebooks and RoI query; in float64
// their rounding (~1e-16) stays far below the bar and below where a sampled RoI or a proposal's rank could flip.
TEST(TrainKernels, TrainingStepsInFloat64GiveTheReferenceLossesAtEveryStep) {
  set_compute_threads(2);
  testing::expect_float64_paths_agree(testing::step_losses_both_paths(static_cast<int>(kSteps), true), kSteps);
}

// The same in float32, as training runs. The reference does not repeat itself to 1e-3 over many steps: run on 1
// thread instead of 2 (other GEMM blockings) its loss moved 2.5e-4 at step 1 and 1.4e-3 by step 10 (voxeld train
// --reference on 4 SynthKITTI frames, losses.csv), as a RoI sampled on one side of an IoU threshold or a proposal's
// rank flips. And its VFE's float32 BatchNorm is 2e-2 off float64 where the fused path's is 1e-5 (above): with the
// kernels alone the first 5 steps agreed within 1.6e-4, with the VFE's points path as well within 3.9e-3. So: each of
// the first 5 steps within 5e-3, and the mean loss within 1%.
TEST(TrainKernels, TrainingStepsGiveTheReferenceLosses) {
  set_compute_threads(2);
  testing::expect_float32_paths_agree(testing::step_losses_both_paths(static_cast<int>(kSteps), false), kSteps);
}

}  // namespace
}  // namespace voxeld::net
