// Sparse 3D convolution and Voxel RoI pooling (model/net/sparse_ops.h): submanifold convolution equals a dense
// Conv3d at the active sites, strided sparse convolution equals a dense strided Conv3d everywhere, both
// differentiate as central differences in double precision say, and RoI pooling's query finds what it should and
// differentiates too.
#include "net/sparse_ops.h"

#include "common/error.h"
#include "net/roi_head.h"
#include "support/sparse_volume_support.h"

#include <gtest/gtest.h>

#include <functional>
#include <random>
#include <set>

namespace voxeld::net {
namespace {

torch::Tensor dense_conv(const SparseVolume& v, const torch::Tensor& weight, const Int3& stride, const Int3& pad) {
  return torch::conv3d(to_dense(v), weight, {}, {stride[0], stride[1], stride[2]}, {pad[0], pad[1], pad[2]});
}

// The dense tensor's values at the given sites: (M, C).
torch::Tensor at_sites(const torch::Tensor& dense, const torch::Tensor& sites) {
  const auto s = sites.to(torch::kInt64);
  return dense.permute({0, 2, 3, 4, 1}).index({s.select(1, 0), s.select(1, 1), s.select(1, 2), s.select(1, 3)});
}

TEST(SparseConv, SubmanifoldEqualsDenseConv3dAtTheActiveSites) {
  for (const Int3& kernel : {Int3{3, 3, 3}, Int3{3, 1, 1}, Int3{1, 3, 3}}) {
    const SparseVolume v = random_volume({5, 7, 6}, 2, 4, 0.3, 11);
    torch::manual_seed(3);
    const auto weight = torch::randn({3, 4, kernel[0], kernel[1], kernel[2]});
    const Rulebook rb = submanifold_rulebook(v.indices, v.shape, kernel);
    const auto sparse = sparse_conv(v.features, sparse_weight_from_dense(weight), rb);
    const auto dense = dense_conv(v, weight, {1, 1, 1}, {kernel[0] / 2, kernel[1] / 2, kernel[2] / 2});
    ASSERT_EQ(sparse.size(0), v.indices.size(0));
    EXPECT_LT((sparse - at_sites(dense, rb.out_indices)).abs().max().item<double>(), 1e-5)
        << "kernel " << kernel[0] << kernel[1] << kernel[2];
  }
}

TEST(SparseConv, StridedEqualsDenseStridedConv3dOnItsOutputSites) {
  for (const Int3& stride : {Int3{2, 2, 2}, Int3{2, 1, 1}}) {
    const SparseVolume v = random_volume({6, 8, 7}, 2, 3, 0.15, 5);
    torch::manual_seed(4);
    const auto weight = torch::randn({5, 3, 3, 3, 3});
    const Int3 pad{1, 1, 1};
    const Rulebook rb = strided_rulebook(v.indices, v.shape, {3, 3, 3}, stride, pad);
    const auto sparse = sparse_conv(v.features, sparse_weight_from_dense(weight), rb);
    const auto dense = dense_conv(v, weight, stride, pad);
    ASSERT_EQ(rb.out_shape[0], dense.size(2));
    ASSERT_EQ(rb.out_shape[1], dense.size(3));
    ASSERT_EQ(rb.out_shape[2], dense.size(4));
    // Equal on the output sites, and the dense output is zero everywhere else (no input reaches there).
    SparseVolume out{sparse, rb.out_indices, rb.out_shape, v.batch_size};
    EXPECT_LT((to_dense(out) - dense).abs().max().item<double>(), 1e-5) << "stride " << stride[0] << stride[1];
    // Every output site is reached by some input: none is spurious.
    EXPECT_GT(sparse.abs().sum(1).min().item<double>(), 0.0);
  }
}

// The inference kernel equals relu(sparse_conv + bias) for the widths it specialises (16, 32, 64), any other
// width, input channels that are not a multiple of four, and the wide (> 128) GEMM fallback.
TEST(SparseConv, FusedInferenceKernelEqualsTheReference) {
  const SparseVolume base = random_volume({6, 9, 8}, 2, 1, 0.3, 17);
  const Rulebook sub = submanifold_rulebook(base.indices, base.shape, {3, 3, 3});
  const Rulebook strided = strided_rulebook(base.indices, base.shape, {3, 3, 3}, {2, 2, 2}, {1, 1, 1});
  for (const auto& [cin, cout] :
       std::vector<std::pair<int64_t, int64_t>>{{16, 16}, {32, 16}, {7, 32}, {16, 64}, {5, 24}, {16, 160}}) {
    torch::manual_seed(cin * 1000 + cout);
    const auto features = torch::randn({base.indices.size(0), cin});
    const auto weight = torch::randn({27, cin, cout});
    const auto bias = torch::randn({cout});
    for (const Rulebook* rb : {&sub, &strided}) {
      const auto expected = torch::relu(sparse_conv(features, weight, *rb) + bias);
      const auto fused = sparse_conv_relu_fused(features, weight.reshape({27 * cin, cout}), bias, *rb);
      ASSERT_EQ(fused.sizes(), expected.sizes());
      EXPECT_LT((fused - expected).abs().max().item<double>(), 1e-4) << cin << " -> " << cout;
      EXPECT_GT(expected.gt(0).sum().item<int64_t>(), 0);
    }
  }
  const auto features = torch::randn({base.indices.size(0), 4});
  EXPECT_THROW(sparse_conv_relu_fused(features, torch::randn({27 * 3, 8}), torch::randn({8}), sub), Error);
}

// Central differences of f at x against autograd's gradient, in double precision.
void expect_gradient_matches(const std::function<torch::Tensor()>& loss, torch::Tensor& x, double tolerance) {
  x.mutable_grad() = torch::Tensor();
  loss().backward();
  const auto analytic = x.grad().clone();
  auto flat = x.detach().view({-1});
  const double eps = 1e-6;
  double worst = 0;
  for (int64_t i = 0; i < flat.numel(); i += std::max<int64_t>(1, flat.numel() / 60)) {
    const double keep = flat[i].item<double>();
    flat[i] = keep + eps;
    const double up = loss().item<double>();
    flat[i] = keep - eps;
    const double down = loss().item<double>();
    flat[i] = keep;
    const double numeric = (up - down) / (2 * eps);
    const double a = analytic.view({-1})[i].item<double>();
    worst = std::max(worst, std::abs(a - numeric) / std::max(1.0, std::abs(numeric)));
  }
  EXPECT_LT(worst, tolerance);
}

TEST(SparseConv, GradientsMatchCentralDifferencesInDouble) {
  SparseVolume v = random_volume({4, 5, 5}, 1, 3, 0.35, 21, torch::kFloat64);
  v.features.requires_grad_(true);
  torch::manual_seed(8);
  auto weight = torch::randn({27, 3, 2}, torch::kFloat64).requires_grad_(true);
  const Rulebook sub = submanifold_rulebook(v.indices, v.shape, {3, 3, 3});
  const Rulebook strided = strided_rulebook(v.indices, v.shape, {3, 3, 3}, {2, 2, 2}, {1, 1, 1});
  for (const Rulebook* rb : {&sub, &strided}) {
    const auto probe = torch::randn({rb->num_out, 2}, torch::kFloat64);
    auto loss = [&] { return (sparse_conv(v.features, weight, *rb) * probe).sum(); };
    expect_gradient_matches(loss, v.features, 1e-7);
    expect_gradient_matches(loss, weight, 1e-7);
  }
}

RoiPoolParams unit_params(int grid, int range, int neighbours, bool max_pool) {
  RoiPoolParams p;
  p.grid = grid;
  p.query_range = range;
  p.max_neighbours = neighbours;
  p.max_pool = max_pool;
  p.voxel_size = {0.5, 0.5, 0.5};
  p.origin = {0, 0, 0};
  return p;
}

TEST(VoxelRoiPooling, QueryFindsTheVoxelsWithinTheManhattanRangeNearestFirst) {
  // Voxels at (z, y, x) = (2, 4, 4) (the RoI's centre), (2, 4, 6) (distance 2) and (2, 4, 7) (distance 3).
  SparseVolume v;
  v.indices = torch::tensor({0, 2, 4, 4, 0, 2, 4, 6, 0, 2, 4, 7}, torch::kInt64).reshape({3, 4});
  v.features = torch::randn({3, 2});
  v.shape = {6, 10, 10};
  // One grid point (grid 1) at the RoI centre, inside voxel (2, 4, 4): centre (2.25, 2.25, 1.25).
  const auto rois = torch::tensor({2.2, 2.3, 1.2, 1.0, 1.0, 1.0, 0.7}, torch::kFloat64).reshape({1, 7});
  const auto batch = torch::zeros({1}, torch::kInt64);
  RoiPoolQuery q = roi_grid_query(v, rois, batch, unit_params(1, 2, 8, true));
  ASSERT_EQ(q.neighbour_rows.size(0), 1);
  EXPECT_EQ(q.neighbour_rows[0][0].item<int64_t>(), 0);   // the voxel holding the point first
  EXPECT_EQ(q.neighbour_rows[0][1].item<int64_t>(), 1);   // distance 2
  EXPECT_EQ(q.neighbour_rows[0][2].item<int64_t>(), -1);  // distance 3 is out of range
  EXPECT_NEAR(q.relative[0][0][0].item<double>(), 2.25 - 2.2, 1e-6);
  EXPECT_NEAR(q.relative[0][1][0].item<double>(), 3.25 - 2.2, 1e-6);
  // At most max_neighbours.
  q = roi_grid_query(v, rois, batch, unit_params(1, 3, 1, true));
  EXPECT_EQ(q.neighbour_rows.size(1), 1);
  EXPECT_EQ(q.neighbour_rows[0][0].item<int64_t>(), 0);
  // Another batch element sees none of them, and pools to zeros.
  const auto other = torch::ones({1}, torch::kInt64);
  q = roi_grid_query(v, rois, other, unit_params(1, 3, 4, true));
  EXPECT_EQ(q.neighbour_rows.ge(0).sum().item<int64_t>(), 0);
  auto mlp = [](const torch::Tensor& x) { return x * 2 + 1; };
  const auto pooled = roi_pool(v, q, unit_params(1, 3, 4, true), mlp, 1);
  EXPECT_EQ(pooled.abs().sum().item<double>(), 0.0);
}

TEST(VoxelRoiPooling, MaxAndAveragePoolingDifferentiateAsCentralDifferencesInDouble) {
  SparseVolume v = random_volume({6, 12, 12}, 2, 3, 0.25, 31, torch::kFloat64);
  v.features.requires_grad_(true);
  const auto rois =
      torch::tensor({3.0, 3.0, 1.5, 2.0, 1.5, 1.2, 0.4, 2.5, 3.5, 1.5, 1.8, 1.6, 1.0, -0.8}, torch::kFloat64)
          .reshape({2, 7});
  const auto batch = torch::tensor({0, 1}, torch::kInt64);
  torch::manual_seed(12);
  auto w = torch::randn({6, 4}, torch::kFloat64).requires_grad_(true);
  for (bool max_pool : {true, false}) {
    const RoiPoolParams p = unit_params(3, 2, 6, max_pool);
    const RoiPoolQuery q = roi_grid_query(v, rois, batch, p);
    EXPECT_GT(q.neighbour_rows.ge(0).sum().item<int64_t>(), 20);
    const auto probe = torch::randn({2, 27, 4}, torch::kFloat64);
    auto mlp = [&](const torch::Tensor& x) { return torch::tanh(x.mm(w)); };
    auto loss = [&] { return (roi_pool(v, q, p, mlp, 2) * probe).sum(); };
    ASSERT_EQ(roi_pool(v, q, p, mlp, 2).sizes(), (std::vector<int64_t>{2, 27, 4}));
    expect_gradient_matches(loss, v.features, 1e-6);
    expect_gradient_matches(loss, w, 1e-6);
  }
}

// The fused pooling (one neighbour search a voxel cell, the point MLP as it goes) equals the query, MLP and
// pooling of roi_pool, for max and average pooling, RoIs partly outside the grid and in a frame with no voxels.
TEST(VoxelRoiPooling, FusedPoolingEqualsQueryMlpAndPool) {
  SparseVolume v = random_volume({6, 16, 16}, 3, 5, 0.2, 33);
  v.indices = v.indices.index_select(0, v.indices.select(1, 0).ne(2).nonzero().squeeze(1));  // frame 2: empty
  v.features = torch::randn({v.indices.size(0), 5});
  const auto rois =
      torch::tensor({4.0, 4.0, 1.5,  3.9, 1.6, 1.5, 0.4, 4.3, 3.8, 1.4, 4.2,  1.8,  1.6, 0.5, 0.2, 7.5, 1.0, 3.0,
                     2.0, 1.5, -2.0, 4.0, 4.0, 1.5, 2.0, 2.0, 2.0, 1.0, 60.0, 60.0, 1.0, 2.0, 2.0, 2.0, 0.0},
                    torch::kFloat64)
          .reshape({5, 7});
  const auto batch = torch::tensor({0, 0, 1, 2, 1}, torch::kInt64);
  torch::manual_seed(5);
  const int64_t c = 16;
  const auto w1 = torch::randn({c, 3 + 5}), b1 = torch::randn({c}), w2 = torch::randn({c, c}) / 4,
             b2 = torch::randn({c});
  auto mlp = [&](const torch::Tensor& x) {
    return torch::relu(torch::addmm(b2, torch::relu(torch::addmm(b1, x, w1.t())), w2.t()));
  };
  for (bool max_pool : {true, false}) {
    const RoiPoolParams p = unit_params(4, 2, 8, max_pool);
    const auto expected = roi_pool(v, roi_grid_query(v, rois, batch, p), p, mlp, 5);  // (5, 64, C)
    auto out = torch::full({5, 64, 2 * c}, -7.0f);
    const RoiPointMlp fused{torch::addmm(b1, v.features, w1.narrow(1, 3, 5).t()), w1.narrow(1, 0, 3), w2, b2};
    roi_pool_fused(v, rois, batch, p, fused, out, c);
    EXPECT_LT((out.narrow(2, c, c) - expected).abs().max().item<double>(), 1e-4) << "max pool " << max_pool;
    EXPECT_EQ(out.narrow(2, 0, c).eq(-7.0f).all().item<bool>(), true);  // other columns untouched
    EXPECT_GT(expected.gt(0).sum().item<int64_t>(), 100);
    EXPECT_EQ(out.select(0, 3).narrow(1, c, c).abs().sum().item<double>(), 0.0);  // the empty frame
  }
}

}  // namespace
}  // namespace voxeld::net

// The RoI head (net/roi_head.h) on three sparse levels: output shapes, a gradient for every parameter, and it
// learns: Adam on one fixed set of sampled RoIs brings the confidence and residual losses down.
namespace voxeld::net {
namespace {

TEST(RoiHead, PoolsThreeLevelsAndLearnsItsTargets) {
  torch::manual_seed(1);
  const Int3 shape{8, 64, 64};
  SparseVolume l0 = random_volume(shape, 1, 8, 0.2, 41);
  const Rulebook down1 = strided_rulebook(l0.indices, shape, {3, 3, 3}, {2, 1, 1}, {1, 1, 1});
  SparseVolume l1{torch::randn({down1.num_out, 12}), down1.out_indices, down1.out_shape, 1};
  const Rulebook down2 = strided_rulebook(l1.indices, l1.shape, {3, 3, 3}, {2, 1, 1}, {1, 1, 1});
  SparseVolume l2{torch::randn({down2.num_out, 16}), down2.out_indices, down2.out_shape, 1};
  const std::vector<SparseVolume> levels = {l0, l1, l2};
  const std::vector<RoiLevel> info = {{8, {0.4, 0.4, 0.5}, 2, {0, -12.8, -3}},
                                      {12, {0.4, 0.4, 1.0}, 2, {0, -12.8, -3}},
                                      {16, {0.4, 0.4, 2.0}, 2, {0, -12.8, -3}}};
  RoiHeadOptions o;
  o.grid = 3;
  o.fc = {64, 64};
  o.dropout = 0;
  RoiHead head(info, o);

  Box3D a, b;
  a.x = 8, a.y = -3, a.z = -1, a.dx = 3.9, a.dy = 1.6, a.dz = 1.56, a.heading = 0.3;
  b = a;
  b.x = 16, b.y = 5, b.heading = -1.2;
  sim::Rng rng(5);
  std::vector<Box3D> proposals;
  for (int i = 0; i < 120; ++i) {
    Box3D p = i % 2 ? a : b;
    p.x += rng.uniform(-1.5, 1.5), p.y += rng.uniform(-1.5, 1.5), p.heading += rng.uniform(-0.4, 0.4);
    proposals.push_back(p);
  }
  RoiSampling sampling;
  sampling.rois_per_frame = 32;
  const std::vector<RoiTarget> targets = sample_roi_targets(proposals, {a, b}, sampling, rng);
  ASSERT_EQ(targets.size(), 32u);
  const auto rois = roi_tensor(targets);
  const auto batch = torch::zeros({32}, torch::kInt64);

  RoiHeadOutput out = head->forward(levels, rois, batch);
  ASSERT_EQ(out.confidence.sizes(), (std::vector<int64_t>{32}));
  ASSERT_EQ(out.residual.sizes(), (std::vector<int64_t>{32, 7}));
  RoiLosses first = roi_losses(out, targets);
  ASSERT_TRUE(std::isfinite(first.total.item<double>()));
  EXPECT_GT(first.foreground, 0);
  first.total.backward();
  for (const auto& p : head->named_parameters()) {
    ASSERT_TRUE(p.value().grad().defined()) << p.key();
    EXPECT_GT(p.value().grad().abs().sum().item<double>(), 0.0) << p.key();
  }
  torch::optim::Adam adam(head->parameters(), torch::optim::AdamOptions(3e-3));
  double last = 0;
  for (int step = 0; step < 80; ++step) {
    adam.zero_grad();
    RoiLosses l = roi_losses(head->forward(levels, rois, batch), targets);
    l.total.backward();
    adam.step();
    last = l.total.item<double>();
  }
  EXPECT_LT(last, 0.5 * first.total.item<double>()) << "first " << first.total.item<double>() << " last " << last;
}

}  // namespace
}  // namespace voxeld::net

// Voxel R-CNN's corner loss: zero where the residuals are the targets, positive and differentiable elsewhere, and
// blind to which way the ground truth faces.
namespace voxeld::net {
namespace {

TEST(RoiLosses, CornerLossIsZeroAtTheTargetAndBlindToDirection) {
  RoiTarget t;
  t.roi = {10, 2, -1, 3.9, 1.6, 1.5, 0.4};
  const Box3D gt{10.4, 2.3, -0.9, 4.1, 1.7, 1.6, 0.5};
  t.regress = true;
  t.residual = encode_roi_residual(t.roi, gt);
  t.confidence = 1;
  const std::vector<RoiTarget> targets = {t};
  auto output = [&](const std::array<float, 7>& r) {
    RoiHeadOutput out;
    out.confidence = torch::full({1}, 3.0);
    out.residual = torch::from_blob(const_cast<float*>(r.data()), {1, 7}, torch::kFloat32).clone().requires_grad_(true);
    return out;
  };
  const RoiLosses exact = roi_losses(output(t.residual), targets, 1, 1, 1);
  const RoiLosses exact_no_corner = roi_losses(output(t.residual), targets, 1, 1, 0);
  EXPECT_NEAR(exact.regression, 0.0, 1e-6);
  EXPECT_NEAR(exact.total.item<double>(), exact_no_corner.total.item<double>(), 1e-6);
  std::array<float, 7> off = t.residual;
  off[0] += 0.2f, off[6] += 0.3f;
  RoiHeadOutput moved = output(off);
  const RoiLosses with_corner = roi_losses(moved, targets, 1, 1, 1);
  const RoiLosses without = roi_losses(output(off), targets, 1, 1, 0);
  EXPECT_GT(with_corner.regression, without.regression + 1e-3);
  with_corner.total.backward();
  EXPECT_GT(moved.residual.grad().abs().sum().item<double>(), 0.0);
  // A prediction turned by pi is the same box: the same corner loss (the residual SmoothL1 alone would differ).
  std::array<float, 7> turned = off;
  turned[6] += static_cast<float>(M_PI);
  const double corner = roi_losses(output(off), targets, 0, 0, 1).regression;
  EXPECT_GT(corner, 0.01);
  EXPECT_NEAR(roi_losses(output(turned), targets, 0, 0, 1).regression, corner, 1e-4);
  EXPECT_GT(roi_losses(output(turned), targets, 0, 1, 0).regression,
            roi_losses(output(off), targets, 0, 1, 0).regression);
}

}  // namespace
}  // namespace voxeld::net
