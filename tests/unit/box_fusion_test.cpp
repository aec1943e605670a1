// Test-time flip's merge (detector/box_fusion.h): the mirror image is exact, a box both views find becomes their
// score-weighted mean with the mean score, a box one view finds keeps half its score.
#include <gtest/gtest.h>

#include <cmath>

#include "detector/box_fusion.h"

namespace voxeld {
namespace {

TEST(BoxFusion, MirrorIsExactAndItsOwnInverse) {
  PointCloud p(2, 4);
  p << 10.5f, -3.25f, -1.f, 0.2f, 4.f, 7.f, 0.5f, 0.9f;
  const PointCloud m = mirror_y(p);
  EXPECT_EQ(m(0, 1), 3.25f);
  EXPECT_EQ(m(1, 1), -7.f);
  EXPECT_EQ(m(0, 0), 10.5f);
  EXPECT_TRUE((mirror_y(m).array() == p.array()).all());
  const Box3D b{12, 2, -1, 4, 1.7, 1.5, 0.4};
  EXPECT_DOUBLE_EQ(mirror_y(b).y, -2);
  EXPECT_DOUBLE_EQ(mirror_y(b).heading, -0.4);
  EXPECT_DOUBLE_EQ(mirror_y(mirror_y(b)).heading, 0.4);
}

TEST(BoxFusion, MatchedBoxesAverageAndSingletonsHalve) {
  const std::vector<ScoredBox> a = {{Box3D{10, 0, -1, 4, 1.6, 1.5, 0.1}, 0.9f, 0},
                                    {Box3D{30, 5, -1, 4, 1.6, 1.5, 0}, 0.8f, 0}};  // clutter: one view only
  // The same car seen by the other view 0.2 m along and pointing the other way (a box turned by pi is the same
  // box), and a car the first view missed.
  const std::vector<ScoredBox> b = {{Box3D{10.2, 0, -1, 4.2, 1.6, 1.5, 0.1 - M_PI + 0.02}, 0.6f, 0},
                                    {Box3D{-8, 3, -1, 4, 1.6, 1.5, 1.0}, 0.7f, 0}};
  const std::vector<ScoredBox> f = fuse_two_views(a, b, 0.5);
  ASSERT_EQ(f.size(), 3u);
  EXPECT_FLOAT_EQ(f[0].score, 0.75f);                    // (0.9 + 0.6) / 2
  EXPECT_NEAR(f[0].box.x, 0.6 * 10 + 0.4 * 10.2, 1e-6);  // weights from float scores
  EXPECT_NEAR(f[0].box.dx, 0.6 * 4 + 0.4 * 4.2, 1e-6);
  EXPECT_NEAR(f[0].box.heading, 0.1 + 0.4 * 0.02, 1e-6);  // the higher-scoring view's direction
  EXPECT_FLOAT_EQ(f[1].score, 0.4f);                      // 0.8 / 2: seen in one view only
  EXPECT_DOUBLE_EQ(f[1].box.x, 30);
  EXPECT_FLOAT_EQ(f[2].score, 0.35f);
  EXPECT_DOUBLE_EQ(f[2].box.x, -8);
  // Another class never matches.
  std::vector<ScoredBox> other = b;
  other[0].class_index = 1;
  EXPECT_EQ(fuse_two_views(a, other, 0.5).size(), 4u);
}

}  // namespace
}  // namespace voxeld
