// SynthKITTI: what it writes reads back as KITTI, its labels agree with its points, and it is deterministic.
#include <gtest/gtest.h>
#include <omp.h>

#include <filesystem>

#include "common/error.h"
#include "common/text.h"
#include "kitti/camera_geometry.h"
#include "kitti/dataset.h"
#include "sim/realism.h"
#include "sim/synth_kitti.h"
#include "support/test_support.h"

namespace voxeld::sim {
namespace {

class SynthDataset : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new testing::TempDir();
    SynthOptions options;
    options.out_dir = dir_->path();
    options.frames = 12;
    options.seed = 42;
    write_dataset(options);
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static testing::TempDir* dir_;
};

testing::TempDir* SynthDataset::dir_ = nullptr;

TEST_F(SynthDataset, EveryFileReadsBackThroughTheKittiDataLayer) {
  const KittiIndex index = KittiIndex::open(dir_->path());
  ASSERT_EQ(index.frame_ids().size(), 12u);
  EXPECT_EQ(index.image_set("train").size() + index.image_set("val").size(), 12u);
  EXPECT_EQ(index.image_set("val").size(), 2u);  // every 5th frame
  for (const std::string& id : index.frame_ids()) {
    const KittiFrame f = index.load(id);
    EXPECT_GT(f.points.rows(), 60000) << id;
    EXPECT_LT(f.points.rows(), 180000) << id;
    ASSERT_TRUE(f.calib.has_value());
    ASSERT_TRUE(f.image_size.has_value());
    EXPECT_EQ(f.image_size->width, 1242);
    EXPECT_EQ(f.image_size->height, 375);
  }
}

TEST_F(SynthDataset, LabelsAgreeWithPointsAndImage) {
  const KittiIndex index = KittiIndex::open(dir_->path());
  int visible = 0, with_points = 0, hidden = 0, empty_and_hidden = 0, empty = 0;
  for (const std::string& id : index.frame_ids()) {
    const KittiFrame f = index.load(id);
    for (const KittiObject& o : f.labels) {
      // 2D boxes lie inside the image.
      EXPECT_GE(o.bbox.x1, 0);
      EXPECT_GE(o.bbox.y1, 0);
      EXPECT_LE(o.bbox.x2, 1241);
      EXPECT_LE(o.bbox.y2, 374);
      EXPECT_LT(o.bbox.x1, o.bbox.x2);
      EXPECT_LT(o.bbox.y1, o.bbox.y2);
      if (o.is_dontcare()) continue;
      EXPECT_NEAR(observation_alpha(o.box), o.alpha, 0.011);
      const Box3D box = camera_to_lidar_box(o.box, *f.calib);
      const int points = count_points_in_box(box, f.points);
      if (o.occluded == 0 && o.truncated < 0.3) {
        ++visible;
        with_points += points > 0;
      }
      if (points == 0) {
        ++empty;
        empty_and_hidden += o.occluded >= 2 || o.truncated > 0.3;
      }
      hidden += o.occluded == 3;
    }
  }
  ASSERT_GT(visible, 30);
  // Every visible object is hit by the LiDAR; an object without points is labelled hidden (or truncated).
  EXPECT_EQ(with_points, visible);
  EXPECT_EQ(empty_and_hidden, empty);
  RecordProperty("fully_hidden", hidden);
}

TEST_F(SynthDataset, DifficultyCountsArePlausible) {
  const KittiIndex index = KittiIndex::open(dir_->path());
  int cars = 0, easy = 0, moderate = 0, hard = 0, pedestrians = 0, dontcare = 0;
  for (const std::string& id : index.frame_ids()) {
    for (const KittiObject& o : index.load(id).labels) {
      if (o.is_dontcare()) ++dontcare;
      if (o.type == "Pedestrian") ++pedestrians;
      if (o.type != "Car") continue;
      ++cars;
      const double h = o.bbox.height();
      easy += h > 40 && o.occluded <= 0 && o.truncated <= 0.15;
      moderate += h > 25 && o.occluded <= 1 && o.truncated <= 0.3;
      hard += h > 25 && o.occluded <= 2 && o.truncated <= 0.5;
    }
  }
  // KITTI's own mix: 238 cars in the 60 real frames, 68 easy, 174 moderate, 203 hard.
  EXPECT_GT(cars, 12 * 2);
  EXPECT_GT(easy, 0);
  EXPECT_LE(easy, moderate);
  EXPECT_LE(moderate, hard);
  EXPECT_LE(hard, cars);
  EXPECT_GT(moderate, cars / 3);
  EXPECT_GT(dontcare, 0);
  EXPECT_GT(pedestrians, 0);
}

TEST(Synth, SameSeedIsByteIdenticalWhateverTheThreadCount) {
  testing::TempDir one, two;
  SynthOptions options;
  options.frames = 4;
  options.seed = 9;
  options.out_dir = one.path();
  const int threads = omp_get_max_threads();
  omp_set_num_threads(1);
  write_dataset(options);
  omp_set_num_threads(2);
  options.out_dir = two.path();
  write_dataset(options);
  omp_set_num_threads(threads);
  for (const char* file : {"velodyne/000003.bin", "label_2/000003.txt", "calib/000000.txt", "image_2/000002.png",
                           "velodyne/000000.bin", "label_2/000001.txt"}) {
    EXPECT_EQ(text::read_file(one.file(std::string("training/") + file)),
              text::read_file(two.file(std::string("training/") + file)))
        << file;
  }
  // Another seed is another dataset.
  EXPECT_NE(generate_frame(9, 0, false).points.rows(), generate_frame(10, 0, false).points.rows());
}

TEST(Synth, BadArgumentsAreClearErrors) {
  SynthOptions options;
  options.out_dir = "/tmp/unused";
  options.frames = -3;
  EXPECT_VOXELD_ERROR(write_dataset(options), "--frames must be positive, got -3");
  testing::TempDir dir;
  testing::write_text(dir.file("a_file"), "x");
  options.frames = 1;
  options.out_dir = dir.file("a_file/dataset");
  EXPECT_VOXELD_ERROR(write_dataset(options), "a_file/dataset", "cannot create directory");
  options.out_dir = dir.path();
  options.val_fraction = 1.5;
  EXPECT_VOXELD_ERROR(write_dataset(options), "--val-fraction");
  options.val_fraction = 0.2;
  options.scene.road_turn = -0.1;
  EXPECT_VOXELD_ERROR(write_dataset(options), "--road-turn");
}

// Angle between two headings as undirected lines, in [0, pi/2].
double line_angle(double a, double b) {
  const double d = std::abs(wrap_angle(a - b));
  return std::min(d, M_PI - d);
}

TEST(Synth, RoadTurnTurnsTheRoadAndItsCars) {
  SceneOptions turned;
  turned.road_turn = M_PI / 4;
  double widest_default = 0, widest_turned = 0;
  int cars = 0, cars_along_road = 0;
  for (uint64_t i = 0; i < 40; ++i) {
    Rng a = Rng::stream(7, i), c = Rng::stream(7, i);
    const Scene plain = generate_scene(a);
    const Scene scene = generate_scene(c, turned);
    widest_default = std::max(widest_default, std::abs(plain.road.heading));
    widest_turned = std::max(widest_turned, std::abs(scene.road.heading));
    EXPECT_LE(std::abs(scene.road.heading), M_PI / 4 + 0.6);
    for (const SceneObject& o : scene.objects) {
      if (o.type != "Car") continue;
      ++cars;
      cars_along_road += line_angle(o.box.heading, scene.road.heading) < 0.35 ? 1 : 0;
    }
  }
  EXPECT_LT(widest_default, 0.5);  // N(0, 0.12): roads ahead
  EXPECT_GT(widest_turned, 0.6);   // some roads crossed at well over 30 degrees
  // The traffic and the parked cars follow the turned road, so their headings spread with it.
  ASSERT_GT(cars, 40);
  EXPECT_GT(cars_along_road, cars * 7 / 10);
}

TEST(Synth, RingsSplitAsInRealScans) {
  const SynthFrame f = generate_frame(5, 0, false);
  EXPECT_EQ(ring_starts(f.points).size(), 64u);
}

TEST(Realism, RealFramesSplitIntoSixtyFourRings) {
  VOXELD_REQUIRE_KITTI();
  const KittiIndex index = KittiIndex::open(testing::kitti_dir());
  for (const char* id : {"000000", "000045", "007051"}) {
    EXPECT_EQ(ring_starts(index.load(id).points).size(), 64u) << id;
  }
}

}  // namespace
}  // namespace voxeld::sim
