#include "kitti/dataset.h"

#include <gtest/gtest.h>

#include <filesystem>

#include "common/error.h"
#include "render/render.h"
#include "support/test_support.h"

namespace fs = std::filesystem;

namespace voxeld {
namespace {

TEST(PngSize, ReadsTheHeaderOfARealPng) {
  testing::TempDir dir;
  BevOptions options;
  options.x_min = 0;
  options.x_max = 30;  // 300 rows
  options.y_min = -10;
  options.y_max = 10;  // 200 columns
  write_png(dir.file("a.png"), render_bev_png(PointCloud(0, 4), {}, options));
  const ImageSize size = read_png_size(dir.file("a.png"));
  EXPECT_EQ(size.width, 200);
  EXPECT_EQ(size.height, 300);
}

TEST(PngSize, RejectsNonPng) {
  testing::TempDir dir;
  testing::write_text(dir.file("fake.png"), "GIF89a this is not a png at all....");
  EXPECT_VOXELD_ERROR(read_png_size(dir.file("fake.png")), "fake.png", "not a PNG file");
  EXPECT_VOXELD_ERROR(read_png_size(dir.file("missing.png")), "missing.png", "no such file");
}

TEST(ImageSet, ReadsIdsAndRejectsGarbage) {
  testing::TempDir dir;
  testing::write_text(dir.file("train.txt"), "000001\n000004\n\n000010\n");
  EXPECT_EQ(read_image_set(dir.file("train.txt")), (std::vector<std::string>{"000001", "000004", "000010"}));
  testing::write_text(dir.file("bad.txt"), "000001\n00a004\n");
  EXPECT_VOXELD_ERROR(read_image_set(dir.file("bad.txt")), "bad.txt:2", "'00a004' is not a frame id");
  testing::write_text(dir.file("two.txt"), "000001 000002\n");
  EXPECT_VOXELD_ERROR(read_image_set(dir.file("two.txt")), "two.txt:1", "one frame id a line");
}

TEST(KittiIndex, IndexesATreeAndLoadsFrames) {
  testing::TempDir dir;
  const fs::path training = fs::path(dir.path()) / "training";
  for (const char* sub : {"velodyne", "label_2", "calib", "ImageSets"}) fs::create_directories(training / sub);
  fs::create_directories(fs::path(dir.path()) / "ImageSets");
  PointCloud cloud(2, 4);
  cloud << 1, 2, 3, 0.5f, 4, 5, 6, 0.25f;
  write_kitti_bin((training / "velodyne" / "000002.bin").string(), cloud);
  write_kitti_bin((training / "velodyne" / "000001.bin").string(), cloud);
  testing::write_text((training / "label_2" / "000001.txt").string(),
                      "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n");
  testing::write_text(dir.file("ImageSets/val.txt"), "000002\n");

  const KittiIndex index = KittiIndex::open(dir.path());
  EXPECT_EQ(index.frame_ids(), (std::vector<std::string>{"000001", "000002"}));
  EXPECT_TRUE(index.frame_ids("testing").empty());
  EXPECT_EQ(index.image_set("val"), (std::vector<std::string>{"000002"}));

  const KittiFramePaths p1 = index.paths("000001");
  EXPECT_FALSE(p1.label.empty());
  EXPECT_TRUE(p1.calib.empty());
  const KittiFrame f1 = index.load("000001");
  EXPECT_EQ(f1.points.rows(), 2);
  ASSERT_EQ(f1.labels.size(), 1u);
  EXPECT_FALSE(f1.calib.has_value());
  EXPECT_TRUE(index.load("000002").labels.empty());

  EXPECT_VOXELD_ERROR(index.paths("000003"), "frame 000003 not in training/velodyne");
  EXPECT_VOXELD_ERROR(index.frame_ids("validation"), "unknown split 'validation'");
  EXPECT_VOXELD_ERROR(index.image_set("test"), "ImageSets/test.txt", "no such file");
}

TEST(KittiIndex, MissingOrEmptyRootIsNotFound) {
  EXPECT_VOXELD_ERROR(KittiIndex::open("/nonexistent/kitti"), "/nonexistent/kitti", "no such KITTI root");
  testing::TempDir dir;
  EXPECT_VOXELD_ERROR(KittiIndex::open(dir.path()), "not a KITTI root");
}

}  // namespace
}  // namespace voxeld
