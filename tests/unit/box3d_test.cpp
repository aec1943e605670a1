#include "geometry/box3d.h"

#include <gtest/gtest.h>

#include <cmath>

#include "common/error.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

TEST(Box3D, WrapAngle) {
  EXPECT_NEAR(wrap_angle(0.5), 0.5, 1e-15);
  EXPECT_NEAR(wrap_angle(3 * M_PI / 2), -M_PI / 2, 1e-12);
  EXPECT_NEAR(wrap_angle(-3 * M_PI / 2), M_PI / 2, 1e-12);
  EXPECT_NEAR(wrap_angle(M_PI), -M_PI, 1e-12);
  for (double a = -20; a < 20; a += 0.37) {
    const double w = wrap_angle(a);
    EXPECT_GE(w, -M_PI);
    EXPECT_LT(w, M_PI);
    EXPECT_NEAR(std::remainder(w - a, 2 * M_PI), 0.0, 1e-9);
  }
}

TEST(Box3D, CornersOfARotatedBox) {
  const Box3D box{10, 5, -1, 4, 2, 1.5, M_PI / 2};
  const Corners3D c = box_corners(box);
  // Heading 90 degrees: the front (+dx/2 along heading) points along +y.
  EXPECT_NEAR(c(0, 0), 10 - 1, 1e-12);  // front-left: forward 2 (=> y+2), left 1 (=> x-1)
  EXPECT_NEAR(c(0, 1), 5 + 2, 1e-12);
  EXPECT_NEAR(c(0, 2), -1 - 0.75, 1e-12);
  EXPECT_NEAR(c(4, 2), -1 + 0.75, 1e-12);
  const Eigen::RowVector3d centroid = c.colwise().mean();
  EXPECT_NEAR(centroid(0), 10, 1e-12);
  EXPECT_NEAR(centroid(1), 5, 1e-12);
  EXPECT_NEAR((c.row(0) - c.row(1)).norm(), 2.0, 1e-12);  // width
  EXPECT_NEAR((c.row(1) - c.row(2)).norm(), 4.0, 1e-12);  // length
}

TEST(Box3D, PointsInsideAndOutside) {
  const Box3D box{0, 0, 0, 4, 2, 2, M_PI / 4};
  EXPECT_TRUE(point_in_box(box, 0, 0, 0));
  EXPECT_TRUE(point_in_box(box, 1.3, 1.3, 0.9));  // along the heading diagonal, inside the length
  EXPECT_FALSE(point_in_box(box, 1.3, -1.3, 0));  // across the heading: beyond the half width
  EXPECT_FALSE(point_in_box(box, 0, 0, 1.01));
  PointCloud cloud(4, 4);
  cloud << 0, 0, 0, 0, 1.3f, 1.3f, 0, 0, 1.3f, -1.3f, 0, 0, 5, 5, 5, 0;
  EXPECT_EQ(count_points_in_box(box, cloud), 2);
  const auto mask = points_in_any_box({box, Box3D{5, 5, 5, 1, 1, 1, 0}}, cloud);
  EXPECT_EQ(mask, (std::vector<bool>{true, true, false, true}));
}

TEST(Box3D, ValidateRejectsDegenerateBoxes) {
  EXPECT_NO_THROW((Box3D{0, 0, 0, 1, 1, 1, 0}.validate()));
  EXPECT_VOXELD_ERROR((Box3D{0, 0, 0, 0, 1, 1, 0}.validate()), "dx must be positive");
  EXPECT_VOXELD_ERROR((Box3D{0, NAN, 0, 1, 1, 1, 0}.validate()), "y is not finite");
}

}  // namespace
}  // namespace voxeld
