// Sim-to-real data: simulated objects ray cast into real scans (sim/hybrid.h), the bank of real objects
// (sim/object_bank.h), the ground estimate, ignored regions and pseudo-labels for self-training.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <map>
#include <set>

#include "common/error.h"
#include "detector/results.h"
#include "detector/roi_targets.h"
#include "detector/sample.h"
#include "detector/targets.h"
#include "geometry/iou.h"
#include "geometry/registration.h"
#include "kitti/camera_geometry.h"
#include "kitti/dataset.h"
#include "sim/ground.h"
#include "sim/hybrid.h"
#include "sim/object_bank.h"
#include "sim/raycast.h"
#include "sim/synth_kitti.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

constexpr double kGroundZ = -1.73;

// A flat road 1.73 m under the sensor, sampled every 0.25 m out to 60 m, and a wall across it at x = 58 m.
PointCloud flat_road_with_wall() {
  std::vector<float> v;
  for (double x = 2.0; x < 60.0; x += 0.25)
    for (double y = -30.0; y < 30.0; y += 0.25) v.insert(v.end(), {float(x), float(y), float(kGroundZ), 0.3f});
  for (double y = -30.0; y < 30.0; y += 0.1)
    for (double z = kGroundZ; z < 3.0; z += 0.1) v.insert(v.end(), {58.0f, float(y), float(z), 0.5f});
  return Eigen::Map<const PointCloud>(v.data(), static_cast<Eigen::Index>(v.size() / 4), 4);
}

double bottom_of(const Box3D& b) {
  return b.z - b.dz / 2;
}

TEST(Ground, FitsAFlatRoadAndKnowsWhereItSawGround) {
  const sim::GroundEstimate g = sim::GroundEstimate::fit(flat_road_with_wall());
  EXPECT_NEAR(g.height(20, 5), kGroundZ, 0.02);
  EXPECT_NEAR(g.plane().x(), 0.0, 1e-3);
  EXPECT_TRUE(g.observed(20, 5));
  EXPECT_FALSE(g.observed(20, 45));  // no points out there
  EXPECT_THROW(sim::GroundEstimate::fit(PointCloud(10, 4)), Error);
}

TEST(Hybrid, AnInsertedObjectRemovesTheRealPointBehindItAndKeepsTheOneBeside) {
  sim::Scene scene;
  scene.has_ground = false;
  sim::Rng rng(3);
  const sim::ObjectShape shape = sim::draw_object_shape(rng, "Car");
  sim::add_object(scene, rng, shape, 15.0, 0.0, kGroundZ, 0.0);
  const Box3D car = scene.objects[0].box;
  // Real returns: behind the car on the ray through its lower body, beside it (that ray misses), and a post in
  // front of it at 10 m on the ray towards the car's side.
  const Eigen::Vector3d towards_body = Eigen::Vector3d(car.x, car.y, kGroundZ + 0.6).normalized();
  const Eigen::Vector3d behind = towards_body * 30.0, beside = Eigen::Vector3d(30.0, 8.0, kGroundZ + 0.6);
  const Eigen::Vector3d post = Eigen::Vector3d(car.x, car.y + 0.3, kGroundZ + 0.6).normalized() * 10.0;
  PointCloud real(3, 4);
  real << float(behind.x()), float(behind.y()), float(behind.z()), 0.4f, float(beside.x()), float(beside.y()),
      float(beside.z()), 0.4f, float(post.x()), float(post.y()), float(post.z()), 0.4f;
  const sim::Scan scan = sim::scan_scene(scene, sim::LidarModel{}, rng);
  ASSERT_GT(scan.points.rows(), 100);  // the car alone, seen by the HDL-64E model
  const sim::MergedScan merged = sim::merge_along_rays(real, scene, scan, rng);
  EXPECT_EQ(merged.real_removed, 1);
  bool behind_kept = false, beside_kept = false, post_kept = false;
  for (Eigen::Index i = 0; i < merged.points.rows(); ++i) {
    if (merged.object[static_cast<size_t>(i)] != -1) continue;
    const Eigen::Vector3d p(merged.points(i, 0), merged.points(i, 1), merged.points(i, 2));
    behind_kept |= (p - behind).norm() < 1e-3, beside_kept |= (p - beside).norm() < 1e-3;
    post_kept |= (p - post).norm() < 1e-3;
  }
  EXPECT_FALSE(behind_kept);
  EXPECT_TRUE(beside_kept);
  EXPECT_TRUE(post_kept);
  // Simulated returns in the post's ray cell lie behind the post: dropped.
  sim::RayCellRanges post_cell;
  post_cell.add(post.x(), post.y(), post.z());
  for (Eigen::Index i = 0; i < merged.points.rows(); ++i) {
    if (merged.object[static_cast<size_t>(i)] < 0) continue;
    EXPECT_FALSE(std::isfinite(post_cell.nearest(merged.points(i, 0), merged.points(i, 1), merged.points(i, 2))))
        << "a simulated return hidden by the post survived";
  }
  EXPECT_GT(merged.simulated_dropped, 0);
  EXPECT_EQ(merged.points.rows(), 2 + scan.points.rows() - merged.simulated_dropped);
}

TEST(Hybrid, InsertedObjectsStandOnTheGroundAndNeverCollide) {
  KittiFrame bg;
  bg.id = "flat";
  bg.points = flat_road_with_wall();
  bg.calib = sim::kitti_calibration();
  // Two labelled cars already there.
  for (const Box3D& b :
       {Box3D{12, 2, kGroundZ + 0.75, 4.0, 1.7, 1.5, 0.0}, Box3D{25, -3, kGroundZ + 0.75, 4.2, 1.7, 1.5, 0.1}}) {
    KittiObject o;
    o.type = "Car";
    o.box = lidar_to_camera_box(b, *bg.calib);
    o.bbox = {100, 100, 200, 200};
    bg.labels.push_back(o);
  }
  int inserted = 0;
  for (uint64_t seed = 1; seed <= 5; ++seed) {
    const sim::HybridFrame f = sim::make_hybrid_frame(bg, {}, nullptr, seed);
    inserted += f.inserted;
    std::vector<Box3D> boxes;
    for (const KittiObject& l : f.labels)
      if (!l.is_dontcare()) boxes.push_back(camera_to_lidar_box(l.box, *bg.calib));
    ASSERT_EQ(static_cast<int>(boxes.size()), 2 + f.inserted - 0);
    for (size_t i = 0; i < boxes.size(); ++i) {
      EXPECT_NEAR(bottom_of(boxes[i]), kGroundZ, 0.03) << "box " << i << " of seed " << seed;
      for (size_t j = i + 1; j < boxes.size(); ++j)
        EXPECT_EQ(rotated_intersection_area(bev_rect(boxes[i]), bev_rect(boxes[j])), 0.0) << i << " " << j;
    }
    // Every inserted object in view returns light; the wall behind them lost the points they hide.
    for (size_t i = 2; i < boxes.size(); ++i) EXPECT_GT(count_points_in_box(boxes[i], f.points), 0) << i;
    EXPECT_GT(f.real_removed, 0);
  }
  EXPECT_GE(inserted, 10);  // 4-10 tried a frame on an open road
  // The same seed gives the same frame.
  EXPECT_EQ(sim::make_hybrid_frame(bg, {}, nullptr, 2).points, sim::make_hybrid_frame(bg, {}, nullptr, 2).points);
}

TEST(ObjectBank, ExtractionRoundTripsALabelledCarsPoints) {
  VOXELD_REQUIRE_KITTI();
  const KittiFrame frame = KittiIndex::open(testing::kitti_dir()).load("000008");
  sim::ObjectBank bank;
  sim::add_to_bank(bank, frame.points, frame.labels, *frame.calib, "kitti:000008", {"Car"}, 20);
  ASSERT_GE(bank.count("Car"), 3);
  for (const sim::BankObject& o : bank.objects) {
    EXPECT_EQ(o.points.rows(), count_points_in_box(o.box, frame.points));
    EXPECT_NEAR(o.range(), std::hypot(o.box.x, o.box.y), 1e-9);
    // Turned about the sensor and back: the same points; turned: the same range and height of every point.
    const sim::PlacedObject turned = sim::rotate_about_sensor(o, 0.4);
    const sim::PlacedObject back = sim::rotate_about_sensor({o.type, turned.box, turned.points, ""}, -0.4);
    EXPECT_LT((back.points - o.points).cwiseAbs().maxCoeff(), 1e-4);
    EXPECT_NEAR(back.box.x, o.box.x, 1e-9);
    EXPECT_NEAR(wrap_angle(back.box.heading - o.box.heading), 0.0, 1e-9);
    for (Eigen::Index i = 0; i < o.points.rows(); ++i) {
      EXPECT_NEAR(std::hypot(turned.points(i, 0), turned.points(i, 1)), std::hypot(o.points(i, 0), o.points(i, 1)),
                  1e-4);
      EXPECT_EQ(turned.points(i, 2), o.points(i, 2));
    }
    EXPECT_EQ(count_points_in_box(turned.box, turned.points), o.points.rows());
  }
}

// The cars (20 points or more) of kitti frames 000003, 000008 and 000045 as a bank.
sim::ObjectBank cars_of_three_frames() {
  const KittiIndex index = KittiIndex::open(testing::kitti_dir());
  sim::ObjectBank bank;
  for (const char* id : {"000003", "000008", "000045"}) {
    const KittiFrame f = index.load(id);
    sim::add_to_bank(bank, f.points, f.labels, *f.calib, id, {"Car"}, 20);
  }
  return bank;
}

TEST(ObjectBank, PastedObjectsStandOnTheGroundHideWhatIsBehindAndNeverCollide) {
  VOXELD_REQUIRE_KITTI();
  const sim::ObjectBank bank = cars_of_three_frames();
  PointCloud scene = flat_road_with_wall();
  const sim::GroundEstimate ground = sim::GroundEstimate::fit(scene);
  std::vector<Box3D> occupied = {Box3D{12, 2, kGroundZ + 0.75, 4.0, 1.7, 1.5, 0.0}};
  sim::Rng rng(5);
  sim::PasteOptions options;
  options.count = 6;
  const Eigen::Index before = scene.rows();
  const auto placed = sim::paste_from_bank(scene, occupied, bank, ground, options, rng);
  ASSERT_GE(placed.size(), 3u);
  ASSERT_EQ(occupied.size(), placed.size() + 1);
  for (size_t i = 0; i < placed.size(); ++i) {
    const Box3D& b = placed[i].box;
    EXPECT_NEAR(bottom_of(b), ground.height(b.x, b.y), 0.02);
    EXPECT_LE(std::abs(std::atan2(b.y, b.x)), options.max_azimuth + 1e-9);
    EXPECT_GE(count_points_in_box(b, scene), options.min_points_kept);
    for (size_t j = 0; j < occupied.size(); ++j)
      if (j != i + 1) {
        EXPECT_EQ(rotated_intersection_area(bev_rect(b), bev_rect(occupied[j])), 0.0);
      }
  }
  EXPECT_LT(scene.rows(), before + 6 * 2000);  // the road and wall points behind the objects went
}

TEST(ObjectBank, EachClassIsPastedAsOftenHoweverFewItsObjects) {
  VOXELD_REQUIRE_KITTI();
  // kitti 000000's pedestrian and 000007's cyclist beside the cars of four frames.
  const KittiIndex index = KittiIndex::open(testing::kitti_dir());
  sim::ObjectBank bank;
  for (const char* id : {"000000", "000007", "000003", "000008", "000045"}) {
    const KittiFrame f = index.load(id);
    sim::add_to_bank(bank, f.points, f.labels, *f.calib, id, {"Car", "Pedestrian", "Cyclist"}, 5);
  }
  ASSERT_GE(bank.count("Car"), 6 * (bank.count("Pedestrian") + bank.count("Cyclist")));
  ASSERT_GE(bank.count("Pedestrian"), 1);
  ASSERT_GE(bank.count("Cyclist"), 1);
  std::map<std::string, int> pasted;
  sim::Rng rng(7);
  sim::PasteOptions options;
  options.count = 3;
  options.types = {"Car", "Pedestrian", "Cyclist"};
  for (int trial = 0; trial < 60; ++trial) {
    PointCloud scene = flat_road_with_wall();
    const sim::GroundEstimate ground = sim::GroundEstimate::fit(scene);
    std::vector<Box3D> occupied;
    for (const sim::PlacedObject& p : sim::paste_from_bank(scene, occupied, bank, ground, options, rng))
      ++pasted[p.type];
  }
  const int total = pasted["Car"] + pasted["Pedestrian"] + pasted["Cyclist"];
  ASSERT_GE(total, 60);
  // A draw by object would paste cars 6 times in 7 or more; a draw by class a third each (binomial spread).
  for (const char* type : {"Car", "Pedestrian", "Cyclist"}) {
    EXPECT_GT(pasted[type], total / 5) << type << ": " << pasted[type] << " of " << total;
    EXPECT_LT(pasted[type], total / 2) << type << ": " << pasted[type] << " of " << total;
  }
  // One class asked for: only that class.
  options.types = {"Pedestrian"};
  PointCloud scene = flat_road_with_wall();
  std::vector<Box3D> occupied;
  for (const sim::PlacedObject& p :
       sim::paste_from_bank(scene, occupied, bank, sim::GroundEstimate::fit(scene), options, rng))
    EXPECT_EQ(p.type, "Pedestrian");
}

TEST(ObjectBank, PasteAlongRaysHidesTheFarSideAndRemovesWhatIsBehind) {
  // An object: a 1 x 1 m wall of points at x = 10; scene: a point right behind it, one beside, one in front.
  sim::PlacedObject object;
  object.type = "Car";
  object.box = Box3D{10.1, 0, 0, 0.4, 1.2, 1.2, 0};
  std::vector<float> v;
  for (double y = -0.5; y <= 0.5; y += 0.02)
    for (double z = -0.5; z <= 0.5; z += 0.05) v.insert(v.end(), {10.0f, float(y), float(z), 0.2f});
  object.points = Eigen::Map<const PointCloud>(v.data(), static_cast<Eigen::Index>(v.size() / 4), 4);
  PointCloud scene(3, 4);
  scene << 20.0f, 0.0f, 0.0f, 0.1f,  // behind: removed
      20.0f, 5.0f, 0.0f, 0.1f,       // beside: kept
      5.0f, 0.1f, 0.05f, 0.1f;       // in front: kept, and the object points behind it hidden
  sim::MergeStats stats;
  const PointCloud merged = sim::paste_along_rays(scene, object, &stats);
  EXPECT_EQ(stats.scene_removed, 1);
  EXPECT_GT(stats.object_hidden, 0);
  EXPECT_EQ(stats.object_kept + stats.object_hidden, object.points.rows());
  EXPECT_EQ(merged.rows(), 2 + stats.object_kept);
  EXPECT_EQ(merged(0, 1), 5.0f);
  EXPECT_EQ(merged(1, 0), 5.0f);
  EXPECT_EQ(scene.rows(), 3);  // the scene itself is left as it was
}

// A face of points 1 cm apart, 2 m wide and 1.5 m high, at `range` straight ahead, in a box 0.4 m deep.
sim::PlacedObject dense_face(double range) {
  sim::PlacedObject o;
  o.type = "Car";
  o.box = Box3D{range + 0.2, 0, kGroundZ + 0.75, 0.4, 2.0, 1.5, 0.0};
  std::vector<float> v;
  for (double y = -0.995; y < 1.0; y += 0.01)
    for (double z = kGroundZ + 0.005; z < kGroundZ + 1.5; z += 0.01)
      v.insert(v.end(), {float(range + 0.01), float(y), float(z), 0.4f});
  o.points = Eigen::Map<const PointCloud>(v.data(), static_cast<Eigen::Index>(v.size() / 4), 4);
  return o;
}

TEST(FarPlacement, AMovedObjectKeepsOneReturnARayAndItsFaces) {
  const sim::PlacedObject face = dense_face(10);
  sim::Rng rng(1);
  // The rays' spreading alone (exponent 2): one return in each sensor cell the face covers at 40 m, 0.18 x 0.35
  // degrees: 2.86 / 0.18 = 15.9 columns by 2.15 / 0.35 = 6.1 rows.
  const sim::PlacedObject far = sim::move_to_range(face, 40.2, 2.0, rng);
  EXPECT_NEAR(std::hypot(far.box.x, far.box.y), 40.2, 1e-9);
  EXPECT_EQ(far.box.y, 0.0);
  EXPECT_EQ(far.box.heading, face.box.heading);
  EXPECT_EQ(far.box.z, face.box.z);
  EXPECT_GE(far.points.rows(), 15 * 6);
  EXPECT_LE(far.points.rows(), 17 * 8);
  EXPECT_EQ(count_points_in_box(far.box, far.points), far.points.rows());
  std::set<std::pair<int, int>> cells;
  for (Eigen::Index i = 0; i < far.points.rows(); ++i) {
    const double x = far.points(i, 0), y = far.points(i, 1), z = far.points(i, 2);
    cells.insert({int(std::floor(std::atan2(y, x) / (0.18 * M_PI / 180))),
                  int(std::floor(std::atan2(z, std::hypot(x, y)) / (0.35 * M_PI / 180)))});
  }
  EXPECT_EQ(cells.size(), static_cast<size_t>(far.points.rows()));  // one return a ray
  // With the real scans' losses (3.6): (40.2 / 10.2)^-1.6 = 0.11 of those returns, drawn.
  const sim::PlacedObject thinner = sim::move_to_range(face, 40.2, 3.6, rng);
  EXPECT_GT(thinner.points.rows(), 0.11 * far.points.rows() / 2);
  EXPECT_LT(thinner.points.rows(), 0.11 * far.points.rows() * 2);
  // Seeded: the same draw gives the same points; nearer is refused.
  sim::Rng a(9), b(9);
  EXPECT_EQ(sim::move_to_range(face, 30, 3.3, a).points, sim::move_to_range(face, 30, 3.3, b).points);
  EXPECT_THROW(sim::move_to_range(face, 5, 3.3, rng), Error);
  // Not moved: every point has a ray of its own at 1 cm apart only where the cells are that fine, so a move to
  // the same range thins too, to the sensor's lattice.
  EXPECT_LT(sim::move_to_range(face, 10.2, 2.0, rng).points.rows(), face.points.rows() / 10);
}

TEST(FarPlacement, NoShareMeansNoDrawAndAShareOfOneMovesEveryObject) {
  sim::Rng a(3), b(3);
  EXPECT_EQ(sim::draw_far_range(12, {}, a), 12);
  EXPECT_EQ(a.next(), b.next());  // nothing drawn
  sim::FarPlacement all;
  all.share = 1;
  all.max_range = 45;
  for (int i = 0; i < 50; ++i) {
    const double r = sim::draw_far_range(12, all, a);
    EXPECT_GE(r, 12);
    EXPECT_LE(r, 45);
  }
  EXPECT_EQ(sim::draw_far_range(47, all, a), 47);  // already that far
}

// Real cars of ../shared/kitti: the unoccluded, untruncated ones, by range.
struct RealCars {
  sim::ObjectBank near;                 // 10-20 m
  std::vector<int> at_30_40, at_40_50;  // their point counts
};
RealCars real_unoccluded_cars() {
  const KittiIndex index = KittiIndex::open(testing::kitti_dir());
  RealCars cars;
  for (const std::string& id : index.split_frames("")) {
    const KittiFrame f = index.load(id);
    std::vector<KittiObject> clear;
    for (const KittiObject& o : f.labels)
      if (o.type == "Car" && o.occluded == 0 && o.truncated < 0.1) clear.push_back(o);
    sim::ObjectBank bank;
    sim::add_to_bank(bank, f.points, clear, *f.calib, id, {"Car"}, 1);
    for (sim::BankObject& o : bank.objects) {
      const double r = o.range();
      if (r >= 10 && r < 20) cars.near.objects.push_back(std::move(o));
      if (r >= 30 && r < 40) cars.at_30_40.push_back(static_cast<int>(o.points.rows()));
      if (r >= 40 && r < 50) cars.at_40_50.push_back(static_cast<int>(o.points.rows()));
    }
  }
  return cars;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[v.size() / 2];
}

TEST(FarPlacement, NearRealCarsMovedFarHaveTheDensityOfRealFarCars) {
  VOXELD_REQUIRE_KITTI();
  const RealCars cars = real_unoccluded_cars();
  ASSERT_GE(cars.near.objects.size(), 10u);
  ASSERT_GE(cars.at_30_40.size(), 10u);
  ASSERT_GE(cars.at_40_50.size(), 10u);
  const double real_35 = median({cars.at_30_40.begin(), cars.at_30_40.end()});
  const double real_45 = median({cars.at_40_50.begin(), cars.at_40_50.end()});
  sim::Rng rng(11);
  const double exponent = sim::FarPlacement{}.density_exponent;
  std::vector<double> moved_35, moved_45, spread_45;
  for (const sim::BankObject& o : cars.near.objects) {
    const sim::PlacedObject p = sim::rotate_about_sensor(o, 0);
    moved_35.push_back(double(sim::move_to_range(p, 35, exponent, rng).points.rows()));
    moved_45.push_back(double(sim::move_to_range(p, 45, exponent, rng).points.rows()));
    spread_45.push_back(double(sim::move_to_range(p, 45, 2.0, rng).points.rows()));
  }
  // Within a factor 1.25 of the real far cars' medians; the rays' spreading alone leaves more than twice as many.
  const double at_35 = median(moved_35), at_45 = median(moved_45), spread = median(spread_45);
  std::printf(
      "median points of %zu unoccluded real cars at 10-20 m moved to 35 m: %.0f (real at 30-40 m: %.0f of "
      "%zu), to 45 m: %.0f (real at 40-50 m: %.0f of %zu; the rays' spreading alone: %.0f)\n",
      cars.near.objects.size(), at_35, real_35, cars.at_30_40.size(), at_45, real_45, cars.at_40_50.size(), spread);
  EXPECT_GT(at_35, real_35 / 1.25) << at_35 << " moved against " << real_35 << " real at 30-40 m";
  EXPECT_LT(at_35, real_35 * 1.25) << at_35 << " moved against " << real_35 << " real at 30-40 m";
  EXPECT_GT(at_45, real_45 / 1.25) << at_45 << " moved against " << real_45 << " real at 40-50 m";
  EXPECT_LT(at_45, real_45 * 1.25) << at_45 << " moved against " << real_45 << " real at 40-50 m";
  EXPECT_GT(spread, 2 * real_45) << spread << " by the rays' spreading alone against " << real_45;
}

TEST(FarPlacement, BankObjectsPastedFarStandThereThinnedAndBehindWhatIsBefore) {
  VOXELD_REQUIRE_KITTI();
  const sim::ObjectBank bank = cars_of_three_frames();
  double nearest_source = 1e9;
  for (const sim::BankObject& o : bank.objects) nearest_source = std::min(nearest_source, o.range());
  sim::PasteOptions options;
  options.count = 4;
  options.far.share = 1;
  options.far.max_range = 50;
  int placed_far = 0;
  for (uint64_t seed = 0; seed < 6; ++seed) {
    PointCloud scene = flat_road_with_wall();
    const sim::GroundEstimate ground = sim::GroundEstimate::fit(scene);
    std::vector<Box3D> occupied;
    sim::Rng rng(seed);
    for (const sim::PlacedObject& p : sim::paste_from_bank(scene, occupied, bank, ground, options, rng)) {
      const double r = std::hypot(p.box.x, p.box.y);
      EXPECT_GE(r, nearest_source - 1e-6);
      EXPECT_LE(r, 50 + 1e-6);
      EXPECT_NEAR(bottom_of(p.box), ground.height(p.box.x, p.box.y), 0.02);
      EXPECT_GE(count_points_in_box(p.box, scene), options.min_points_kept);
      placed_far += r > 30;
    }
  }
  EXPECT_GE(placed_far, 3);
}

TEST(FarPlacement, GroundTruthSamplingMovesEntriesFarAndLabelsOnlyWhatStaysVisible) {
  DetectorConfig c = load_config("cpu_default");
  c.aug_gt_sampling = 6;
  c.aug_far_share = 1;
  c.aug_far_max_range = 50;
  c.aug_object_rotation = 0, c.aug_object_translation = 0, c.aug_global_rotation = 0;
  c.aug_global_scale = {1, 1};
  c.aug_flip = false;
  // A database of one dense car 12 m ahead; a scene with a wall across the road at 25 m, 4 m wide, hiding whatever
  // is moved behind it.
  GtDatabase db;
  const sim::PlacedObject car = dense_face(12);
  db.entries.push_back({car.box, 0, car.points});
  db.by_class = {{0}};
  std::vector<float> v;
  for (double x = 2; x < 60; x += 0.25)
    for (double y = -8; y <= 8; y += 0.25) v.insert(v.end(), {float(x), float(y), float(kGroundZ), 0.3f});
  for (double y = -2; y <= 2; y += 0.05)
    for (double z = kGroundZ + 0.3; z < 1.0; z += 0.05) v.insert(v.end(), {25.0f, float(y), float(z), 0.5f});
  Sample s;
  s.points = Eigen::Map<const PointCloud>(v.data(), static_cast<Eigen::Index>(v.size() / 4), 4);
  // Without the scene's ground nothing is moved: the entry is pasted where it was.
  {
    Sample a = s;
    sim::Rng rng(1);
    augment(a, c, &db, rng);
    ASSERT_EQ(a.gt.size(), 1u);
    EXPECT_EQ(a.gt[0].box.x, car.box.x);
  }
  s.ground = sim::GroundEstimate::fit(s.points);
  int labelled = 0, moved = 0;
  for (uint64_t seed = 0; seed < 10; ++seed) {
    Sample a = s;
    sim::Rng rng(seed);
    augment(a, c, &db, rng);
    for (const GroundTruth& g : a.gt) {
      ++labelled;
      const double r = std::hypot(g.box.x, g.box.y);
      EXPECT_GE(r, 12.2);
      EXPECT_LT(r, 25) << "moved behind the wall, it is hidden and unlabelled";
      EXPECT_NEAR(bottom_of(g.box), kGroundZ, 0.05);  // stood on the ground
      moved += r > 12.5;
      EXPECT_GE(count_points_in_box(g.box, a.points), c.aug_gt_min_points);
      // Every point of it is on a ray that misses the labelled objects nearer on the same line (over whose tops
      // the sensor, 1.73 m above the road, sees a farther one's upper rows).
      for (const GroundTruth& nearer : a.gt) {
        if (std::hypot(nearer.box.x, nearer.box.y) >= r) continue;
        for (Eigen::Index i = 0; i < a.points.rows(); ++i) {
          const float x = a.points(i, 0), y = a.points(i, 1), z = a.points(i, 2);
          if (!point_in_box(g.box, x, y, z)) continue;
          EXPECT_GE(sim::ray_enters_box(nearer.box, x, y, z), std::sqrt(x * x + y * y + z * z) - 0.2);
        }
      }
    }
  }
  EXPECT_GE(labelled, 3);
  EXPECT_GE(moved, 2);
}

TEST(IgnoredRegions, MakeAnchorsNeitherPositiveNorNegative) {
  DetectorConfig c = load_config("cpu_default");
  const AnchorSet anchors = make_anchors(c);
  const Box3D at_anchor = anchors.boxes[anchors.boxes.size() / 2 + 1];
  const AnchorTargets none = assign_targets(c, anchors, {});
  const AnchorTargets ignored = assign_targets(c, anchors, {{at_anchor, -1}});
  const AnchorTargets object = assign_targets(c, anchors, {{at_anchor, 0}});
  EXPECT_EQ(ignored.num_positive, 0);
  int became_ignored = 0;
  for (size_t i = 0; i < anchors.boxes.size(); ++i) {
    EXPECT_EQ(none.labels[i], 0);
    if (object.labels[i] == 1) {
      EXPECT_EQ(ignored.labels[i], -1) << "an anchor positive for an object must be ignored for the region";
      ++became_ignored;
    }
    if (ignored.labels[i] == -1) {
      EXPECT_LT(ignored.direction[i], 0);
    }
  }
  EXPECT_GT(became_ignored, 0);
  EXPECT_EQ(ignored.num_negative,
            none.num_negative - static_cast<int>(std::count(ignored.labels.begin(), ignored.labels.end(), -1)));
}

TEST(IgnoredRegions, ADontCareWithABoxIsIgnoredAndTheSecondStageDrawsNoRoiOnIt) {
  const Calibration& calib = sim::kitti_calibration();
  const DetectorConfig c = load_config("cpu_default_roi");
  const Box3D box{20, 1, -0.98, 4, 1.7, 1.5, 0.2};
  KittiObject region, plain;
  region.type = plain.type = "DontCare";
  region.box = lidar_to_camera_box(box, calib);
  plain.box = CameraBox{-1, -1, -1, -1000, -1000, -1000, -10};
  const auto gt = ground_truth_of({region, plain}, calib, c);
  ASSERT_EQ(gt.size(), 1u);
  EXPECT_EQ(gt[0].class_index, -1);
  EXPECT_NEAR(gt[0].box.x, 20, 1e-6);
  // RoIs: proposals on the region are never drawn; a far one still is.
  std::vector<Box3D> proposals = {box, Box3D{box.x + 0.3, box.y, box.z, 4, 1.7, 1.5, 0.2},
                                  Box3D{40, -5, -1, 4, 1.7, 1.5, 0}};
  sim::Rng rng(1);
  const auto rois = sample_roi_targets(proposals, {}, RoiSampling{}, rng, {box});
  ASSERT_EQ(rois.size(), 1u);
  EXPECT_NEAR(rois[0].roi.x, 40, 1e-9);
  sim::Rng rng2(1);
  EXPECT_EQ(sample_roi_targets(proposals, {}, RoiSampling{}, rng2).size(), 3u);
}

TEST(PseudoLabels, ConfidentBoxesAreLabelsUncertainOnesIgnoredRegions) {
  const Calibration& calib = sim::kitti_calibration();
  std::vector<Detection> dets = {{Box3D{15, 0, -0.98, 3.9, 1.6, 1.5, 0}, 0, "Car", 0.9f},
                                 {Box3D{25, 3, -0.98, 3.9, 1.6, 1.5, 0}, 0, "Car", 0.45f},
                                 {Box3D{35, -3, -0.98, 3.9, 1.6, 1.5, 0}, 0, "Car", 0.1f}};
  const auto labels = pseudo_labels(dets, calib, kKittiImageSize, 0.6, 0.3);
  ASSERT_EQ(labels.size(), 2u);
  EXPECT_EQ(labels[0].type, "Car");
  EXPECT_FALSE(labels[0].score.has_value());
  EXPECT_EQ(labels[1].type, "DontCare");
  EXPECT_GT(labels[1].box.l, 0);
  // Through the label file format and back: a label and an ignored region.
  const auto parsed = parse_labels(format_labels(labels), "pseudo");
  const auto gt = ground_truth_of(parsed, calib, load_config("cpu_default"));
  ASSERT_EQ(gt.size(), 2u);
  EXPECT_EQ(gt[0].class_index, 0);
  EXPECT_EQ(gt[1].class_index, -1);
  EXPECT_NEAR(gt[1].box.x, 25, 0.02);
  EXPECT_THROW(pseudo_labels(dets, calib, kKittiImageSize, 0.3, 0.6), Error);
  EXPECT_THROW(pseudo_labels(dets, calib, kKittiImageSize, 1.5, 0.3), Error);
}

// Ego-motion by ICP: a real scan moved by a known motion (1.2 m ahead, 0.4 m aside, 1.5 degrees of yaw: a car's
// 0.1 s between scans) and registered back from the identity.
TEST(ScanRegistration, RecoversAKnownMotionOfARealScan) {
  VOXELD_REQUIRE_KITTI();
  const PointCloud scan = KittiIndex::open(testing::kitti_dir()).load("000003").points;
  Eigen::Isometry3d truth = Eigen::Isometry3d::Identity();
  truth.rotate(Eigen::AngleAxisd(1.5 * M_PI / 180, Eigen::Vector3d::UnitZ()));
  truth.pretranslate(Eigen::Vector3d(1.2, 0.4, 0.0));
  // moving = truth^-1 applied to the scan, so that truth takes moving's points back onto the scan.
  PointCloud moving = scan;
  const Eigen::Isometry3d inverse = truth.inverse();
  for (Eigen::Index i = 0; i < moving.rows(); ++i) {
    const Eigen::Vector3d p = inverse * Eigen::Vector3d(scan(i, 0), scan(i, 1), scan(i, 2));
    moving(i, 0) = static_cast<float>(p.x()), moving(i, 1) = static_cast<float>(p.y());
    moving(i, 2) = static_cast<float>(p.z());
  }
  const ScanRegistration r = register_scans(scan, moving);
  EXPECT_TRUE(r.converged);
  EXPECT_LT((r.motion.translation() - truth.translation()).norm(), 0.05);
  const double yaw = std::atan2(r.motion.rotation()(1, 0), r.motion.rotation()(0, 0));
  EXPECT_NEAR(yaw * 180 / M_PI, 1.5, 0.1);
  // A sequence of the two: the second scan's pose in the first's frame is that motion.
  const auto poses = sequence_poses({scan, moving});
  ASSERT_EQ(poses.size(), 2u);
  EXPECT_LT((poses[1].translation() - truth.translation()).norm(), 0.05);
  EXPECT_THROW(register_scans(scan, PointCloud(10, 4)), Error);
}

// Ego-motion over a real drive: drive 0052's raw scans 7 to 14 are the labelled frames 001497 and 004587. Their
// parked cars, moved by the sequence's pose, land on where they were labelled 0.7 s before; without it they are
// about 1.6 m off.
TEST(ScanRegistration, SequencePosesLayADrivesParkedCarsOntoTheirEarlierLabels) {
  const std::string extra = testing::shared_dir() + "/kitti_extra";
  const std::string raw = extra + "/raw/2011_09_26_drive_0052_sync/velodyne_points/data/";
  if (!std::filesystem::is_directory(raw)) GTEST_SKIP() << "no " << raw << ": the raw drive is absent";
  std::vector<PointCloud> scans;
  for (int i = 7; i <= 14; ++i) {
    char name[32];
    std::snprintf(name, sizeof(name), "%010d.bin", i);
    scans.push_back(read_kitti_bin(raw + name));
  }
  const auto poses = sequence_poses(scans);
  ASSERT_EQ(poses.size(), 8u);
  const KittiIndex index = KittiIndex::open(extra);
  const KittiFrame first = index.load("001497"), last = index.load("004587");
  const auto centres = [](const KittiFrame& f) {
    std::vector<Eigen::Vector3d> c;
    for (const KittiObject& o : f.labels)
      if (!o.is_dontcare()) {
        const Box3D b = camera_to_lidar_box(o.box, *f.calib);
        c.emplace_back(b.x, b.y, b.z);
      }
    return c;
  };
  const auto before = centres(first), after = centres(last);
  const auto landed = [&](const Eigen::Isometry3d& motion, double within) {
    int n = 0;
    for (const Eigen::Vector3d& p : after) {
      const Eigen::Vector3d q = motion * p;
      bool hit = false;
      for (const Eigen::Vector3d& b : before) hit = hit || std::hypot(q.x() - b.x(), q.y() - b.y()) < within;
      n += hit ? 1 : 0;
    }
    return n;
  };
  // Most of the eight labelled vehicles are parked; the lead car and the truck beside move.
  EXPECT_GE(landed(poses.back(), 0.3), 5) << "travelled " << poses.back().translation().norm() << " m";
  EXPECT_LE(landed(Eigen::Isometry3d::Identity(), 0.3), 1);
  EXPECT_NEAR(poses.back().translation().norm(), 1.6, 0.2);
}

// Temporal self-training labels: a car seen in every scan (where the ego-motion puts it) stays a label; one seen in
// a single scan flickers and becomes an ignored region; an uncertain one is an ignored region as before.
TEST(PseudoLabels, AConfidentBoxThatFlickersIsIgnoredAndASteadyOneIsALabel) {
  const Calibration& calib = sim::kitti_calibration();
  // The sensor drives 1 m ahead a scan: a parked car at x = 20 in scan 0 is at 19 in scan 1 and 18 in scan 2.
  std::vector<Eigen::Isometry3d> poses;
  for (int i = 0; i < 3; ++i) poses.push_back(Eigen::Isometry3d(Eigen::Translation3d(i * 1.0, 0, 0)));
  const auto car = [](double x, double y, float score) {
    return Detection{Box3D{x, y, -0.98, 3.9, 1.6, 1.5, 0}, 0, "Car", score};
  };
  std::vector<std::vector<Detection>> scans = {
      {car(20, 2, 0.9f), car(30, -4, 0.4f)},
      {car(19.1, 2, 0.8f), car(25, 6, 0.95f)},  // a flicker at (25, 6) in scan 1 alone
      {car(18, 2.1, 0.5f)}};                    // the parked car less sure, still seen
  int flickering = -1;
  const auto labels =
      temporal_pseudo_labels(scans, poses, calib, kKittiImageSize, 0.6, 0.3, TemporalCheck{}, &flickering);
  ASSERT_EQ(labels.size(), 3u);
  EXPECT_EQ(flickering, 1);
  const auto types = [](const std::vector<KittiObject>& l) {
    std::vector<std::string> t;
    for (const KittiObject& o : l) t.push_back(o.type);
    return t;
  };
  EXPECT_EQ(types(labels[0]), (std::vector<std::string>{"Car", "DontCare"}));
  EXPECT_EQ(types(labels[1]), (std::vector<std::string>{"Car", "DontCare"}));
  EXPECT_GT(labels[1][1].box.l, 0);  // the flicker keeps its 3D box: an ignored region, not KITTI's 2D DontCare
  EXPECT_EQ(types(labels[2]), (std::vector<std::string>{"DontCare"}));
  // Without the ego-motion the parked car moves 1 m a scan and still agrees at 2 m, not at 0.5 m.
  const std::vector<Eigen::Isometry3d> still(3, Eigen::Isometry3d::Identity());
  TemporalCheck tight;
  tight.match_distance = 0.5;
  temporal_pseudo_labels(scans, still, calib, kKittiImageSize, 0.6, 0.3, tight, &flickering);
  EXPECT_EQ(flickering, 3);
  temporal_pseudo_labels(scans, poses, calib, kKittiImageSize, 0.6, 0.3, tight, &flickering);
  EXPECT_EQ(flickering, 1);
  EXPECT_THROW(temporal_pseudo_labels(scans, {poses[0]}, calib, kKittiImageSize, 0.6, 0.3, TemporalCheck{}), Error);
}

// voxeld mine-negatives' choice: confident detections far from every label (of any type), not in a DontCare
// region, as result lines of what the detector claimed.
TEST(HardNegatives, ConfidentDetectionsFarFromEveryLabelAreNegatives) {
  const Calibration& calib = sim::kitti_calibration();
  const auto label_at = [&](const std::string& type, const Box3D& b) {
    KittiObject o;
    o.type = type;
    o.box = lidar_to_camera_box(b, calib);
    return o;
  };
  const Box3D car{15, 0, -0.98, 3.9, 1.6, 1.5, 0}, walker{25, 3, -0.9, 0.8, 0.6, 1.7, 0};
  std::vector<KittiObject> labels = {label_at("Car", car), label_at("Pedestrian", walker)};
  // A DontCare region around where a detection at (40, -12) projects.
  const Detection hidden{Box3D{40, -12, -0.98, 3.9, 1.6, 1.5, 0}, 0, "Car", 0.8f};
  const auto projected = detections_to_kitti({hidden}, calib, kKittiImageSize);
  ASSERT_EQ(projected.size(), 1u);
  KittiObject dontcare;
  dontcare.type = "DontCare";
  dontcare.bbox = projected[0].bbox;
  dontcare.box = CameraBox{-1, -1, -1, -1000, -1000, -1000, -10};
  labels.push_back(dontcare);
  const std::vector<Detection> dets = {
      {Box3D{15.4, 0.3, -0.98, 3.9, 1.6, 1.5, 0.1}, 0, "Car", 0.9f},  // the car
      {Box3D{26, 4, -0.98, 3.9, 1.6, 1.5, 0}, 0, "Car", 0.7f},        // 1.4 m from the pedestrian
      {Box3D{35, -3, -0.98, 3.9, 1.6, 1.5, 0}, 0, "Car", 0.75f},      // clutter
      {Box3D{30, 8, -0.98, 3.9, 1.6, 1.5, 0}, 0, "Car", 0.2f},        // too unsure
      hidden,
      {Box3D{-20, 0, -0.98, 3.9, 1.6, 1.5, 0}, 0, "Car", 0.9f}};  // behind the camera: not in the image
  const auto negatives = false_positives(dets, labels, calib, kKittiImageSize, 0.3, 2.0);
  ASSERT_EQ(negatives.size(), 1u);
  EXPECT_EQ(negatives[0].type, "Car");
  EXPECT_NEAR(negatives[0].score.value_or(0), 0.75, 1e-6);
  EXPECT_NEAR(negatives[0].box.z, 35, 0.5);  // camera z: ahead
  // A smaller clearance lets the one beside the pedestrian through; a higher score keeps only the car-like one.
  EXPECT_EQ(false_positives(dets, labels, calib, kKittiImageSize, 0.3, 1.0).size(), 2u);
  EXPECT_TRUE(false_positives(dets, labels, calib, kKittiImageSize, 0.8, 2.0).empty());
  EXPECT_THROW(false_positives(dets, labels, calib, kKittiImageSize, 1.5, 2.0), Error);
  EXPECT_THROW(false_positives(dets, labels, calib, kKittiImageSize, 0.3, -1.0), Error);
}

// aug_negative_objects: the negative bank's clutter is pasted into the frame, points and all, and labelled nothing.
TEST(HardNegatives, PastedNegativesAddPointsAndNoLabel) {
  // A negative: a 2 x 1 m patch of a hedge, 0.2 m off a flat road, recorded at (20, -4).
  sim::BankObject hedge;
  hedge.type = "Car";
  hedge.box = Box3D{20, -4, -1.0, 3.6, 1.2, 1.4, 0.3};
  std::vector<float> v;
  for (double x = -1.2; x <= 1.2; x += 0.1)
    for (double z = -1.4; z <= -0.4; z += 0.1) v.insert(v.end(), {float(20 + x), -4.0f, float(z), 0.3f});
  hedge.points = Eigen::Map<const PointCloud>(v.data(), static_cast<Eigen::Index>(v.size() / 4), 4);
  sim::ObjectBank negatives;
  negatives.objects.push_back(hedge);
  DetectorConfig c = load_config("cpu_default");
  c.aug_negative_objects = 1;
  c.aug_gt_sampling = 0, c.aug_object_rotation = 0, c.aug_object_translation = 0;
  c.aug_flip = false, c.aug_global_rotation = 0, c.aug_global_scale = {1, 1};
  // The road and the wall hold no point above the ground short of the wall: the hedge's are the only ones.
  const auto hedge_points = [](const PointCloud& p) {
    int n = 0;
    for (Eigen::Index i = 0; i < p.rows(); ++i) n += p(i, 0) < 50 && p(i, 2) > kGroundZ + 0.2 ? 1 : 0;
    return n;
  };
  int pasted = 0;
  for (uint64_t seed = 1; seed <= 10; ++seed) {
    Sample s;
    s.points = flat_road_with_wall();
    s.ground = sim::GroundEstimate::fit(s.points);
    s.gt = {{Box3D{12, 2, -0.98, 3.9, 1.6, 1.5, 0}, 0}};
    ASSERT_EQ(hedge_points(s.points), 0);
    sim::Rng rng(seed);
    augment(s, c, nullptr, rng, nullptr, &negatives);
    ASSERT_EQ(s.gt.size(), 1u) << "a negative is never a label";
    EXPECT_NEAR(s.gt[0].box.x, 12, 1e-9);
    pasted += hedge_points(s.points) > 100 ? 1 : 0;
  }
  EXPECT_GE(pasted, 5);  // most frames have room for it
  // With the key at 0, nothing is pasted.
  Sample s;
  s.points = flat_road_with_wall();
  s.ground = sim::GroundEstimate::fit(s.points);
  c.aug_negative_objects = 0;
  sim::Rng rng(1);
  augment(s, c, nullptr, rng, nullptr, &negatives);
  EXPECT_EQ(hedge_points(s.points), 0);
}

}  // namespace
}  // namespace voxeld
