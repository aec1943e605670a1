// The KITTI data layer and camera geometry, checked on the 60 real frames in ../shared/kitti against the
// reference figures of its README and points_in_boxes.tsv.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <sstream>

#include "common/text.h"
#include "kitti/camera_geometry.h"
#include "kitti/dataset.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

struct ReferenceObject {
  std::string frame;
  int index;
  std::string type;
  double truncated;
  int occluded;
  int points_in_box;
  Box2D label_box, projected_box;
};

Box2D parse_box(const std::string& s) {
  Box2D b;
  char comma;
  std::istringstream in(s);
  in >> b.x1 >> comma >> b.y1 >> comma >> b.x2 >> comma >> b.y2;
  return b;
}

std::vector<ReferenceObject> read_reference() {
  const std::string content = text::read_file(testing::kitti_dir() + "/points_in_boxes.tsv");
  std::vector<ReferenceObject> rows;
  const auto lines = text::split_lines(content);
  for (size_t i = 1; i < lines.size(); ++i) {
    if (lines[i].empty()) continue;
    std::vector<std::string> f;
    std::string line(lines[i]);
    std::istringstream in(line);
    for (std::string cell; std::getline(in, cell, '\t');) f.push_back(cell);
    if (f.size() < 16) continue;
    rows.push_back({f[0], std::stoi(f[1]), f[2], std::stod(f[3]), std::stoi(f[4]), std::stoi(f[12]), parse_box(f[13]),
                    parse_box(f[14])});
  }
  return rows;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? NAN : v[v.size() / 2];
}

class RealKitti : public ::testing::Test {
 protected:
  void SetUp() override {
    VOXELD_REQUIRE_KITTI();
    index_ = std::make_unique<KittiIndex>(KittiIndex::open(testing::kitti_dir()));
  }
  std::unique_ptr<KittiIndex> index_;
};

TEST_F(RealKitti, AllSixtyFramesParse) {
  const auto ids = index_->frame_ids();
  ASSERT_EQ(ids.size(), 60u);
  EXPECT_EQ(index_->image_set("all").size(), 60u);
  EXPECT_EQ(index_->image_set("train").size() + index_->image_set("val").size(), 60u);
  size_t cars = 0;
  for (const auto& id : ids) {
    const KittiFrame frame = index_->load(id);
    EXPECT_GT(frame.points.rows(), 50000) << id;
    EXPECT_TRUE(frame.calib.has_value()) << id;
    for (const auto& o : frame.labels) cars += o.type == "Car";
  }
  EXPECT_EQ(cars, 238u);  // the README's count
}

TEST_F(RealKitti, LabelBoxesRoundTripLidarCamera) {
  double worst_m = 0, worst_rad = 0;
  for (const auto& id : index_->frame_ids()) {
    const KittiFrame frame = index_->load(id);
    for (const auto& o : frame.labels) {
      if (o.is_dontcare()) continue;
      const Box3D lidar = camera_to_lidar_box(o.box, *frame.calib);
      const CameraBox back = lidar_to_camera_box(lidar, *frame.calib);
      worst_m = std::max({worst_m, std::abs(back.x - o.box.x), std::abs(back.y - o.box.y), std::abs(back.z - o.box.z),
                          std::abs(back.h - o.box.h), std::abs(back.w - o.box.w), std::abs(back.l - o.box.l)});
      worst_rad = std::max(worst_rad, std::abs(std::remainder(back.ry - o.box.ry, 2 * M_PI)));
      // And the other way round, starting from the LiDAR box.
      const Box3D again = camera_to_lidar_box(back, *frame.calib);
      worst_m =
          std::max({worst_m, std::abs(again.x - lidar.x), std::abs(again.y - lidar.y), std::abs(again.z - lidar.z)});
      worst_rad = std::max(worst_rad, std::abs(std::remainder(again.heading - lidar.heading, 2 * M_PI)));
    }
  }
  EXPECT_LT(worst_m, 1e-6);
  EXPECT_LT(worst_rad, 1e-9);
}

TEST_F(RealKitti, FieldOfViewCropMatchesVelodyneReduced) {
  const std::map<std::string, size_t> expected = {{"000000", 20285}, {"000001", 18630}, {"000002", 20210},
                                                  {"000003", 18911}, {"000004", 19063}, {"000005", 19962},
                                                  {"000006", 19473}, {"000007", 19423}, {"000008", 17238}};
  for (const auto& [id, count] : expected) {
    const KittiFrame frame = index_->load(id);
    ASSERT_TRUE(frame.image_size.has_value()) << id;
    const PointCloud cropped = crop_to_field_of_view(frame.points, *frame.calib, *frame.image_size);
    EXPECT_EQ(static_cast<size_t>(cropped.rows()), count) << id;
  }
}

TEST_F(RealKitti, PointsInBoxesMatchReference) {
  // Counted in the camera frame as the label defines the box. The reference computed the same test in double
  // precision from the float32 points; a point lying on a face within rounding can fall either way, so allow two.
  const auto reference = read_reference();
  ASSERT_GT(reference.size(), 300u);
  std::map<std::string, KittiFrame> frames;
  int exact = 0, worst = 0, worst_lidar_frame = 0;
  for (const auto& r : reference) {
    if (!frames.count(r.frame)) frames.emplace(r.frame, index_->load(r.frame));
    const KittiFrame& frame = frames.at(r.frame);
    // obj_index counts the label's lines; DontCare lines are left out of the reference but keep their index.
    ASSERT_LT(static_cast<size_t>(r.index), frame.labels.size());
    const KittiObject& o = frame.labels[static_cast<size_t>(r.index)];
    ASSERT_EQ(o.type, r.type) << r.frame << " #" << r.index;
    const int count = count_points_in_camera_box(o.box, frame.points, *frame.calib);
    const int diff = std::abs(count - r.points_in_box);
    // The LiDAR-frame Box3D (what the detector uses) drops the camera/LiDAR tilt of ~0.3 degrees: ground points
    // under a box's bottom face flip in or out. Recorded, not asserted tightly.
    const int lidar_count = count_points_in_box(camera_to_lidar_box(o.box, *frame.calib), frame.points);
    worst_lidar_frame = std::max(worst_lidar_frame, std::abs(lidar_count - r.points_in_box));
    EXPECT_LE(diff, 2) << r.frame << " #" << r.index << " " << r.type << ": " << count << " vs " << r.points_in_box;
    exact += diff == 0;
    worst = std::max(worst, diff);
  }
  RecordProperty("exact", exact);
  RecordProperty("worst", worst);
  RecordProperty("worst_lidar_frame", worst_lidar_frame);
  std::printf("points in boxes: %d of %zu exact, worst difference %d (camera frame), %d (LiDAR-frame Box3D)\n", exact,
              reference.size(), worst, worst_lidar_frame);
  EXPECT_GT(exact, static_cast<int>(reference.size() * 9 / 10));
}

TEST_F(RealKitti, ProjectedBoxesMatchLabelBoxesAndAlpha) {
  const auto reference = read_reference();
  std::vector<double> ious, alpha_errors;
  double worst_reference_gap = 0;
  std::map<std::string, KittiFrame> frames;
  for (const auto& r : reference) {
    if (!frames.count(r.frame)) frames.emplace(r.frame, index_->load(r.frame));
    const KittiFrame& frame = frames.at(r.frame);
    const KittiObject& o = frame.labels[static_cast<size_t>(r.index)];
    alpha_errors.push_back(std::abs(std::remainder(observation_alpha(o.box) - o.alpha, 2 * M_PI)));
    // Only 000000-000008 ship their image, so only they have a known size to clip to; elsewhere the box is left
    // unclipped, which changes nothing for the untruncated objects the IoU median is taken over.
    const ImageSize size = frame.image_size.value_or(ImageSize{1 << 16, 1 << 16});
    const auto projected = project_to_image_box(camera_box_corners(o.box), *frame.calib, size);
    ASSERT_TRUE(projected.has_value()) << r.frame << " #" << r.index;
    if (frame.image_size) {  // the same clipped projection as the reference's
      worst_reference_gap =
          std::max({worst_reference_gap, std::abs(projected->x1 - r.projected_box.x1),
                    std::abs(projected->x2 - r.projected_box.x2), std::abs(projected->y1 - r.projected_box.y1),
                    std::abs(projected->y2 - r.projected_box.y2)});
    }
    if (r.truncated < 0.1 && r.occluded <= 1) ious.push_back(iou_2d(*projected, o.bbox));
  }
  ASSERT_FALSE(ious.empty());
  std::printf("projected vs label 2D boxes: median IoU %.3f over %zu objects; alpha error median %.4f, max %.4f rad\n",
              median(ious), ious.size(), median(alpha_errors),
              *std::max_element(alpha_errors.begin(), alpha_errors.end()));
  EXPECT_GE(median(ious), 0.95);
  EXPECT_LT(worst_reference_gap, 0.01);  // the reference prints two decimals
  EXPECT_LT(*std::max_element(alpha_errors.begin(), alpha_errors.end()), 0.035);
  EXPECT_LT(median(alpha_errors), 0.01);
}

}  // namespace
}  // namespace voxeld
