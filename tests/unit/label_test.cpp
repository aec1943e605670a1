#include "kitti/label.h"

#include <gtest/gtest.h>

#include "common/error.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

TEST(Labels, ParsesLabelAndResultLines) {
  const auto objects = parse_labels(
      "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n"
      "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n"
      "\n"
      "Pedestrian 0.25 1 0.10 1 2 3 4 1.8 0.6 0.9 1 2 3 0.2 0.875\n",
      "000001.txt");
  ASSERT_EQ(objects.size(), 3u);
  EXPECT_EQ(objects[0].type, "Car");
  EXPECT_DOUBLE_EQ(objects[0].bbox.x2, 614.12);
  EXPECT_DOUBLE_EQ(objects[0].box.h, 1.65);
  EXPECT_DOUBLE_EQ(objects[0].box.l, 3.64);
  EXPECT_DOUBLE_EQ(objects[0].box.z, 46.70);
  EXPECT_DOUBLE_EQ(objects[0].box.ry, -1.59);
  EXPECT_FALSE(objects[0].score.has_value());
  EXPECT_TRUE(objects[1].is_dontcare());
  EXPECT_EQ(objects[1].occluded, -1);
  EXPECT_EQ(objects[2].occluded, 1);
  ASSERT_TRUE(objects[2].score.has_value());
  EXPECT_DOUBLE_EQ(*objects[2].score, 0.875);
}

TEST(Labels, FormatRoundTrips) {
  const std::string text = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n";
  const auto objects = parse_labels(text, "a");
  EXPECT_EQ(format_labels(objects), text);
  auto with_score = objects;
  with_score[0].score = 0.9312;
  const auto back = parse_labels(format_results(with_score), "b");
  ASSERT_EQ(back.size(), 1u);
  EXPECT_DOUBLE_EQ(*back[0].score, 0.9312);
  EXPECT_DOUBLE_EQ(back[0].box.x, -0.65);
}

TEST(Labels, WrongFieldCountNamesFileAndLine) {
  EXPECT_VOXELD_ERROR(parse_labels("Car 0 0 0 1 2 3 4 1 1 1 1 1 1 0\nCar 0 0 0 1 2 3\n", "000007.txt"), "000007.txt:2",
                      "expected 15 fields", "got 7");
}

TEST(Labels, NonNumericFieldIsNamed) {
  EXPECT_VOXELD_ERROR(parse_labels("Car 0 0 0 1 2 3 4 1.5 wide 1 1 1 1 0\n", "l.txt"), "l.txt:1", "field w",
                      "'wide' is not a number");
  EXPECT_VOXELD_ERROR(parse_labels("Car 0 0 0 1 2 3 4 1 1 1 1 1 1 0 nan\n", "r.txt"), "r.txt:1", "field score",
                      "not a finite number");
  EXPECT_VOXELD_ERROR(parse_labels("Car 0 x 0 1 2 3 4 1 1 1 1 1 1 0\n", "l.txt"), "field occluded");
}

TEST(Labels, UnknownClassIsAnError) {
  EXPECT_VOXELD_ERROR(parse_labels("Bus 0 0 0 1 2 3 4 1 1 1 1 1 1 0\n", "l.txt"), "l.txt:1", "field type",
                      "unknown class 'Bus'", "Car");
}

TEST(Labels, Iou2D) {
  const Box2D a{0, 0, 10, 10}, b{5, 0, 15, 10};
  EXPECT_NEAR(iou_2d(a, b), 50.0 / 150.0, 1e-12);
  EXPECT_DOUBLE_EQ(iou_2d(a, a), 1.0);
  EXPECT_DOUBLE_EQ(iou_2d(a, {20, 20, 30, 30}), 0.0);
}

}  // namespace
}  // namespace voxeld
