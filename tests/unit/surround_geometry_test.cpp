// Surround detection's geometry (detector/surround.h): exact quarter turns, sectors that a turned scan only
// permutes, wedges that share every azimuth out, the sectors' grid, and the seams' merge.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "common/error.h"
#include "detector/surround.h"

namespace voxeld {
namespace {

PointCloud random_scan(int n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> xy(-60, 60), z(-3, 1), r(0, 1);
  PointCloud cloud(n, 4);
  for (int i = 0; i < n; ++i) cloud.row(i) << xy(rng), xy(rng), z(rng), r(rng);
  return cloud;
}

bool same_bits(const PointCloud& a, const PointCloud& b) {
  return a.rows() == b.rows() && (a.array() == b.array()).all();
}

TEST(SurroundGeometry, QuarterTurnsAreExact) {
  const PointCloud scan = random_scan(5000, 1);
  PointCloud turned = scan;
  for (int k = 0; k < 4; ++k) turned = turn_quarters(turned, 1);
  EXPECT_TRUE(same_bits(turned, scan));
  EXPECT_TRUE(same_bits(turn_quarters(turn_quarters(scan, 3), -3), scan));
  PointCloud one(1, 4);
  one << 1.5f, 2.25f, -1.f, 0.5f;
  const PointCloud q = turn_quarters(one, 1);  // counter-clockwise: +x becomes +y
  EXPECT_EQ(q(0, 0), -2.25f);
  EXPECT_EQ(q(0, 1), 1.5f);
  EXPECT_EQ(q(0, 2), -1.f);
  EXPECT_EQ(q(0, 3), 0.5f);

  const Box3D box{10, -2, -1, 4, 1.7, 1.5, 3.0};
  const Box3D half = turn_quarters(box, 2);
  EXPECT_DOUBLE_EQ(half.x, -10);
  EXPECT_DOUBLE_EQ(half.y, 2);
  EXPECT_NEAR(half.heading, 3.0 - M_PI, 1e-12);  // wrapped to [-pi, pi)
  EXPECT_DOUBLE_EQ(half.dx, 4);
  const Box3D back = turn_quarters(turn_quarters(box, 3), -3);
  EXPECT_DOUBLE_EQ(back.x, box.x);
  EXPECT_NEAR(back.heading, box.heading, 1e-12);
}

TEST(SurroundGeometry, ATurnedScanGivesTheSameSectorsInAnotherOrder) {
  const PointCloud scan = random_scan(20000, 2);
  for (int q = 1; q < 4; ++q) {
    const PointCloud turned = turn_quarters(scan, q);
    for (int k = 0; k < kSurroundSectors; ++k) {
      // Sector k of the turned scan looks where sector k - q of the original looked.
      EXPECT_TRUE(same_bits(sector_points(turned, k, 2.0), sector_points(scan, ((k - q) % 4 + 4) % 4, 2.0)))
          << "turn " << q << ", sector " << k;
    }
  }
}

TEST(SurroundGeometry, EveryAzimuthBelongsToExactlyOneWedge) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> xy(-50, 50);
  for (int i = 0; i < 20000; ++i) {
    Box3D b{xy(rng), xy(rng), 0, 4, 1.6, 1.5, 0};
    if (i < 8) b.x = (i % 2 ? -1 : 1) * 7.5, b.y = (i / 2 % 2 ? -1 : 1) * 7.5;  // exactly on the seams
    int owners = 0;
    for (int k = 0; k < kSurroundSectors; ++k) owners += centre_in_wedge(turn_quarters(b, -k)) ? 1 : 0;
    ASSERT_EQ(owners, 1) << b.x << ", " << b.y;
  }
  // A sector keeps the points of its wedge and `margin` metres beyond each side, no more.
  PointCloud probe(4, 4);
  probe << 10, 11.9, 0, 0,  // 45 degrees + 1.34 m: within 2 m of the wedge
      10, 12.9, 0, 0,       // 2.05 m beyond the seam
      -3, 0, 0, 0,          // behind
      30, -29, 0, 0;        // inside, near the other seam
  const PointCloud kept = sector_points(probe, 0, 2.0);
  ASSERT_EQ(kept.rows(), 2);
  EXPECT_EQ(kept(0, 1), 11.9f);
  EXPECT_EQ(kept(1, 1), -29.f);
}

TEST(SurroundGeometry, SectorGridCoversTheWedgeCorners) {
  DetectorConfig c = load_config("cpu_default");  // x 0 .. 51.2, y +/- 25.6, 0.4 m cells
  const SurroundGeometry g = surround_geometry(c, 2.0, 8);
  // 51.2 / sqrt(2) + 2 = 38.2 m, rounded up to whole steps of 4 cells (8 across the full width): 38.4 m.
  EXPECT_EQ(g.sector_range[1], -38.4);
  EXPECT_EQ(g.sector_range[4], 38.4);
  EXPECT_DOUBLE_EQ(g.sector_range[0], c.point_range[0]);
  EXPECT_DOUBLE_EQ(g.sector_range[3], c.point_range[3]);
  EXPECT_DOUBLE_EQ(g.full_radius, 51.2);
  c.point_range = g.sector_range;
  EXPECT_NO_THROW(c.validate());
  EXPECT_EQ(c.grid()[1] % 8, 0);
  // A range already wider than the wedge needs is kept.
  DetectorConfig wide = load_config("cpu_default");
  wide.point_range[1] = -60, wide.point_range[4] = 60;
  EXPECT_DOUBLE_EQ(surround_geometry(wide, 2.0, 8).sector_range[4], 60);
}

TEST(SurroundGeometry, MergeTurnsBoxesBackAndKeepsASeamCarOnce) {
  std::vector<std::vector<ScoredBox>> per_sector(kSurroundSectors);
  // Sector 2 (looking back) sees a car 12 m ahead of it: 12 m behind the sensor, heading turned by pi.
  per_sector[2].push_back({Box3D{12, 0.5, -1, 4, 1.7, 1.5, 0.2}, 0.9f, 0});
  // A car on the 45-degree seam, placed by sectors 0 and 1 each 0.3 m across into the other's wedge.
  const Box3D seam{20, 20.4, -1, 4, 1.7, 1.5, 0.8};  // sensor frame, just inside sector 1's wedge
  per_sector[0].push_back({seam, 0.8f, 0});
  Box3D seam_from_1 = turn_quarters(Box3D{20.4, 20, -1, 4, 1.7, 1.5, 0.8}, -1);  // just inside sector 0's wedge
  per_sector[1].push_back({seam_from_1, 0.7f, 0});
  // The vehicle the sensor rides on, seen by the sector looking back: its box holds the sensor, dropped.
  per_sector[2].push_back({Box3D{0.3, 0.4, -0.9, 4.1, 1.7, 1.6, 3.05}, 0.46f, 0});
  EXPECT_TRUE(holds_sensor(Box3D{0.3, 0.4, -0.9, 4.1, 1.7, 1.6, 3.05}));
  EXPECT_FALSE(holds_sensor(Box3D{0.3, 1.0, -0.9, 4.1, 1.7, 1.6, 0}));        // beside it, 0.15 m clear
  EXPECT_TRUE(holds_sensor(Box3D{0.3, 1.0, -0.9, 4.1, 1.7, 1.6, M_PI / 2}));  // turned across it
  // A box outside its sector's wedge (it belongs to the sector beside): dropped.
  per_sector[3].push_back({Box3D{5, 30, -1, 4, 1.7, 1.5, 0}, 0.95f, 0});

  const std::vector<ScoredBox> merged = merge_sector_boxes(per_sector, 1.0, 0.1, 100);
  ASSERT_EQ(merged.size(), 2u);
  EXPECT_FLOAT_EQ(merged[0].score, 0.9f);
  EXPECT_NEAR(merged[0].box.x, -12, 1e-12);
  EXPECT_NEAR(merged[0].box.y, -0.5, 1e-12);
  EXPECT_NEAR(merged[0].box.heading, 0.2 - M_PI, 1e-12);
  EXPECT_FLOAT_EQ(merged[1].score, 0.8f);  // the seam car once, the higher-scoring sector's box
  EXPECT_NEAR(merged[1].box.y, 20.4, 1e-12);
  // Without the tolerance both sectors would drop their box and the seam car would be lost.
  EXPECT_EQ(merge_sector_boxes(per_sector, 0.0, 0.1, 100).size(), 1u);
}

TEST(SurroundGeometry, FieldOfViewNames) {
  EXPECT_EQ(parse_field_of_view("front"), FieldOfView::Front);
  EXPECT_EQ(parse_field_of_view("full"), FieldOfView::Full);
  EXPECT_STREQ(field_of_view_name(FieldOfView::Full), "full");
  try {
    parse_field_of_view("360", "--fov");
    FAIL() << "accepted 360";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("--fov must be front or full, got '360'"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace voxeld
