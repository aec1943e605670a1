#include "geometry/iou.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "common/error.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

TEST(Iou, AnalyticCases) {
  const Box3D a{0, 0, 0, 4, 2, 2, 0.3};
  EXPECT_NEAR(bev_iou(a, a), 1.0, 1e-12);
  EXPECT_NEAR(iou_3d(a, a), 1.0, 1e-12);
  EXPECT_EQ(bev_iou(a, Box3D{20, 0, 0, 4, 2, 2, 0.3}), 0.0);  // disjoint
  // Contained: a 2 x 1 x 1 box inside a 4 x 2 x 2 one.
  EXPECT_NEAR(iou_3d(Box3D{0, 0, 0, 4, 2, 2, 0}, Box3D{0.5, 0.2, 0.1, 2, 1, 1, 0}), 2.0 / 16.0, 1e-12);
  EXPECT_NEAR(bev_iou(Box3D{0, 0, 0, 4, 2, 2, 0}, Box3D{0.5, 0.2, 0.1, 2, 1, 1, 0}), 2.0 / 8.0, 1e-12);
  // A square and itself turned by 45 degrees: a regular octagon, IoU = 1 / sqrt(2).
  EXPECT_NEAR(bev_iou(Box3D{0, 0, 0, 2, 2, 1, 0}, Box3D{0, 0, 0, 2, 2, 1, M_PI / 4}), 1.0 / std::sqrt(2.0), 1e-12);
  // Turned by 90 degrees: a square is itself, a 4 x 2 rectangle overlaps in 2 x 2.
  EXPECT_NEAR(bev_iou(Box3D{0, 0, 0, 2, 2, 1, 0}, Box3D{0, 0, 0, 2, 2, 1, M_PI / 2}), 1.0, 1e-12);
  EXPECT_NEAR(bev_iou(Box3D{0, 0, 0, 4, 2, 1, 0}, Box3D{0, 0, 0, 4, 2, 1, M_PI / 2}), 4.0 / 12.0, 1e-12);
  // Touching edges and touching corners: zero area.
  EXPECT_NEAR(bev_iou(Box3D{0, 0, 0, 2, 2, 1, 0}, Box3D{2, 0, 0, 2, 2, 1, 0}), 0.0, 1e-12);
  EXPECT_NEAR(bev_iou(Box3D{0, 0, 0, 2, 2, 1, 0}, Box3D{2, 2, 0, 2, 2, 1, 0}), 0.0, 1e-12);
  // Inside in BEV, apart in height.
  const Box3D low{0, 0, 0, 4, 2, 1, 0}, high{0, 0, 3, 2, 1, 1, 0};
  EXPECT_NEAR(bev_iou(low, high), 0.25, 1e-12);
  EXPECT_EQ(iou_3d(low, high), 0.0);
  // Half overlap in height only.
  EXPECT_NEAR(iou_3d(Box3D{0, 0, 0, 2, 2, 2, 0}, Box3D{0, 0, 1, 2, 2, 2, 0}), 4.0 / 12.0, 1e-12);
}

// A low-discrepancy sequence gives a Monte Carlo estimate with error ~1e-4 at 60k samples, far below 0.005.
double halton(int index, int base) {
  double f = 1, r = 0;
  for (int i = index; i > 0; i /= base) {
    f /= base;
    r += f * (i % base);
  }
  return r;
}

TEST(Iou, AgreesWithMonteCarloAndIsSymmetric) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> pos(-1.5, 1.5), size(0.5, 4.0), angle(-M_PI, M_PI), zpos(-0.8, 0.8);
  constexpr int kPairs = 1000, kSamples = 40000;
  double worst = 0;
  for (int p = 0; p < kPairs; ++p) {
    const Box3D a{pos(rng), pos(rng), zpos(rng), size(rng), size(rng), size(rng) / 2, angle(rng)};
    const Box3D b{pos(rng), pos(rng), zpos(rng), size(rng), size(rng), size(rng) / 2, angle(rng)};
    const double exact = iou_3d(a, b);
    ASSERT_LE(exact, 1.0);
    ASSERT_NEAR(exact, iou_3d(b, a), 1e-12);
    ASSERT_NEAR(bev_iou(a, b), bev_iou(b, a), 1e-12);
    // Sample the bounding box of both boxes' corners.
    Eigen::RowVector3d lo = box_corners(a).colwise().minCoeff().cwiseMin(box_corners(b).colwise().minCoeff());
    Eigen::RowVector3d hi = box_corners(a).colwise().maxCoeff().cwiseMax(box_corners(b).colwise().maxCoeff());
    int in_a = 0, in_b = 0, in_both = 0;
    for (int s = 1; s <= kSamples; ++s) {
      const double x = lo(0) + halton(s, 2) * (hi(0) - lo(0));
      const double y = lo(1) + halton(s, 3) * (hi(1) - lo(1));
      const double z = lo(2) + halton(s, 5) * (hi(2) - lo(2));
      const bool ia = point_in_box(a, x, y, z), ib = point_in_box(b, x, y, z);
      in_a += ia;
      in_b += ib;
      in_both += ia && ib;
    }
    const double estimate = static_cast<double>(in_both) / (in_a + in_b - in_both);
    worst = std::max(worst, std::abs(estimate - exact));
    EXPECT_NEAR(exact, estimate, 0.005) << "pair " << p;
  }
  RecordProperty("worst_monte_carlo_gap", std::to_string(worst));
}

TEST(Iou, MatricesMatchPairwiseCalls) {
  const std::vector<Box3D> a = {{0, 0, 0, 4, 2, 2, 0.3}, {5, 5, 0, 3, 1.5, 1.5, -1.0}};
  const std::vector<Box3D> b = {{0.5, 0, 0, 4, 2, 2, 0.1}, {5, 4.5, 0.2, 3, 1.5, 1.5, -0.8}, {30, 0, 0, 1, 1, 1, 0}};
  const Eigen::MatrixXd bev = bev_iou_matrix(a, b), full = iou_3d_matrix(a, b);
  ASSERT_EQ(bev.rows(), 2);
  ASSERT_EQ(bev.cols(), 3);
  for (size_t i = 0; i < a.size(); ++i)
    for (size_t j = 0; j < b.size(); ++j) {
      EXPECT_DOUBLE_EQ(bev(static_cast<long>(i), static_cast<long>(j)), bev_iou(a[i], b[j]));
      EXPECT_DOUBLE_EQ(full(static_cast<long>(i), static_cast<long>(j)), iou_3d(a[i], b[j]));
    }
  const Eigen::MatrixXd image = iou_2d_matrix({{0, 0, 10, 10}}, {{5, 0, 15, 10}, {0, 0, 10, 10}});
  EXPECT_NEAR(image(0, 0), 1.0 / 3.0, 1e-12);
  EXPECT_NEAR(image(0, 1), 1.0, 1e-12);
}

TEST(Iou, DegenerateBoxesAreErrors) {
  const Box3D ok{0, 0, 0, 1, 1, 1, 0};
  EXPECT_VOXELD_ERROR(bev_iou(ok, Box3D{0, 0, 0, 0, 1, 1, 0}), "dx must be positive");
  EXPECT_VOXELD_ERROR(iou_3d(ok, Box3D{0, 0, 0, 1, -1, 1, 0}), "dy must be positive");
  EXPECT_VOXELD_ERROR(iou_3d(Box3D{0, 0, 0, 1, 1, 1, NAN}, ok), "heading is not finite");
  EXPECT_VOXELD_ERROR(bev_iou_matrix({ok}, {Box3D{NAN, 0, 0, 1, 1, 1, 0}}), "x is not finite");
  EXPECT_VOXELD_ERROR(rotated_iou(Rect2D{0, 0, 1, 1, 0}, Rect2D{0, 0, 0, 1, 0}), "sizes must be positive");
}

}  // namespace
}  // namespace voxeld
