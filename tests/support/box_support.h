// Box comparisons for unit tests. Apart from test_support.h because it pulls in Eigen, which must come before
// httplib in the integration tests (httplib's <resolv.h> defines a `_res` macro that breaks Eigen).
#pragma once

#include <gtest/gtest.h>

#include "geometry/box3d.h"

namespace voxeld::testing {

// Two boxes equal field by field within tolerance (the heading compared as given, not modulo 2 pi).
inline void expect_box_near(const Box3D& actual, const Box3D& expected, double tolerance) {
  EXPECT_NEAR(actual.x, expected.x, tolerance);
  EXPECT_NEAR(actual.y, expected.y, tolerance);
  EXPECT_NEAR(actual.z, expected.z, tolerance);
  EXPECT_NEAR(actual.dx, expected.dx, tolerance);
  EXPECT_NEAR(actual.dy, expected.dy, tolerance);
  EXPECT_NEAR(actual.dz, expected.dz, tolerance);
  EXPECT_NEAR(actual.heading, expected.heading, tolerance);
}

}  // namespace voxeld::testing
