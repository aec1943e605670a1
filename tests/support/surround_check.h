// Surround detection (net/surround.h) on the real full 360-degree scans of ../shared, with the served model:
// quarter turns of a scan give, turned back, the cars fov=front finds ahead; and with the scan turned half round
// and its ahead half removed, fov=full finds the labelled cars behind as well as fov=front finds them ahead. The
// unit test runs it on every other scan (tests/unit/surround_test.cpp), the benchmarks on all of them
// (tests/bench/long_checks.cpp).
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "detector/sample.h"
#include "detector/surround.h"
#include "geometry/iou.h"
#include "kitti/dataset.h"
#include "net/detector.h"
#include "net/surround.h"
#include "support/test_support.h"

namespace voxeld::testing {

namespace fs = std::filesystem;

struct Scan {
  std::string name;
  PointCloud points;
  std::vector<GroundTruth> cars;  // labelled cars (LiDAR frame); none for the raw scans
  bool labelled = false;
};

// Every full scan of ../shared: the labelled object frames of kitti, kitti_extra and kitti_drive0005, and the raw
// drive 0052's 78 unlabelled scans.
inline std::vector<Scan> full_scans(const DetectorConfig& config, size_t stride) {
  std::vector<Scan> scans;
  for (const char* set : {"kitti", "kitti_extra", "kitti_drive0005"}) {
    const std::string root = shared_dir() + "/" + set;
    if (!fs::is_directory(root + "/training/velodyne")) continue;
    const KittiIndex index = KittiIndex::open(root);
    const std::vector<std::string> ids = index.frame_ids();
    for (size_t k = 0; k < ids.size(); k += stride) {
      KittiFrame frame = index.load(ids[k]);
      const std::string& id = ids[k];
      Scan s{std::string(set) + ":" + id, std::move(frame.points), {}, frame.calib && !frame.labels.empty()};
      if (s.labelled) {
        for (const GroundTruth& g : ground_truth_of(frame.labels, *frame.calib, config))
          if (g.class_index == 0) s.cars.push_back(g);
      }
      scans.push_back(std::move(s));
    }
  }
  const std::string raw = shared_dir() + "/kitti_extra/raw/2011_09_26_drive_0052_sync/velodyne_points/data";
  if (fs::is_directory(raw)) {
    std::vector<std::string> files;
    for (const auto& e : fs::directory_iterator(raw))
      if (e.path().extension() == ".bin") files.push_back(e.path().string());
    std::sort(files.begin(), files.end());
    for (size_t k = 0; k < files.size(); k += stride)
      scans.push_back({"raw0052:" + fs::path(files[k]).stem().string(), read_point_cloud(files[k]), {}, false});
  }
  return scans;
}

// A car "ahead": its centre in the front wedge (|y| < x) and its whole box inside the front range, so fov=front
// sees it whole (a car cut by the front range's edge, or at the side beyond the x = 0 cut, fov=front sees in part
// and fov=full whole: the two boxes are not comparable there).
inline bool ahead_and_whole(const Box3D& b, const DetectorConfig& c) {
  if (!(std::abs(b.y) < b.x)) return false;
  const auto corners = box_corners(b);
  for (int i = 0; i < 4; ++i) {
    if (corners(i, 0) < c.point_range[0] || corners(i, 0) > c.point_range[3] || corners(i, 1) < c.point_range[1] ||
        corners(i, 1) > c.point_range[4])
      return false;
  }
  return true;
}

// Counts the cars a detection overlaps at BEV IoU >= 0.5 (the lenient KITTI threshold).
inline void recall(const std::vector<GroundTruth>& cars, const std::vector<Detection>& detections, int* found) {
  for (const GroundTruth& g : cars) {
    for (const Detection& d : detections) {
      if (d.label == "Car" && bev_iou(g.box, d.box) >= 0.5) {
        ++*found;
        break;
      }
    }
  }
}

// Every `stride`-th full scan of each source (1: all of them): the quarter-turn and behind checks of the header.
inline void check_surround_on_real_scans(size_t stride) {
  set_compute_threads(2);
  auto model = Detector::load(std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_real_roi.ckpt");
  const DetectorConfig& config = model->config();
  const std::vector<Scan> scans = full_scans(config, stride);
  if (scans.empty())
    GTEST_SKIP() << "no ../shared/kitti, kitti_extra or kitti_drive0005: the real full scans are absent";
  SurroundDetector surround(*model);
  EXPECT_DOUBLE_EQ(surround.geometry().full_radius, config.point_range[3]);  // every azimuth out to the front's range

  int ahead = 0, matched = 0, exact_checked = 0;
  int cars = 0, found_front = 0, found_behind = 0;
  for (size_t i = 0; i < scans.size(); ++i) {
    const Scan& scan = scans[i];
    const std::vector<Detection> front = model->detect(scan.points);
    // One quarter turn a scan, 90, 180 and 270 degrees in turn.
    const int q = 1 + static_cast<int>(i % 3);
    std::vector<Detection> full = surround.detect(turn_quarters(scan.points, q));
    for (Detection& d : full) d.box = turn_quarters(d.box, -q);
    for (const Detection& f : front) {
      if (f.score < 0.5 || !ahead_and_whole(f.box, config)) continue;
      ++ahead;
      bool hit = false;
      for (const Detection& d : full) {
        hit = hit || (std::hypot(d.box.x - f.box.x, d.box.y - f.box.y) <= 0.3 &&
                      std::abs(wrap_angle(d.box.heading - f.box.heading)) <= 0.1 && d.label == f.label);
      }
      matched += hit ? 1 : 0;
      if (!hit && ahead - matched <= 10)
        std::printf("  %s: front car at (%.1f, %.1f), score %.2f, unmatched\n", scan.name.c_str(), f.box.x, f.box.y,
                    f.score);
    }
    // Turned by a quarter, the sectors are the same clouds in another order: the boxes agree to float rounding.
    if (i < 3) {
      const std::vector<Detection> base = surround.detect(scan.points);
      ASSERT_EQ(base.size(), full.size()) << scan.name;
      for (size_t j = 0; j < base.size(); ++j) {
        EXPECT_NEAR(base[j].box.x, full[j].box.x, 1e-4) << scan.name;
        EXPECT_NEAR(base[j].box.y, full[j].box.y, 1e-4) << scan.name;
        EXPECT_NEAR(std::abs(wrap_angle(base[j].box.heading - full[j].box.heading)), 0, 1e-4) << scan.name;
        EXPECT_NEAR(base[j].score, full[j].score, 1e-4) << scan.name;
      }
      ++exact_checked;
    }
    if (!scan.labelled) continue;
    // The labelled cars in front mode's range, on the scan itself; then the scan turned half round with its ahead
    // half (x > 0) removed, so the same cars are behind the sensor and nothing ahead is left.
    std::vector<GroundTruth> in_range;
    for (const GroundTruth& g : scan.cars) {
      if (g.box.x >= config.point_range[0] && g.box.x <= config.point_range[3] && g.box.y >= config.point_range[1] &&
          g.box.y <= config.point_range[4])
        in_range.push_back(g);
    }
    cars += static_cast<int>(in_range.size());
    recall(in_range, front, &found_front);
    const PointCloud turned = turn_quarters(scan.points, 2);
    PointCloud behind(turned.rows(), 4);
    Eigen::Index n = 0;
    for (Eigen::Index r = 0; r < turned.rows(); ++r)
      if (turned(r, 0) <= 0) behind.row(n++) = turned.row(r);
    behind.conservativeResize(n, 4);
    std::vector<GroundTruth> turned_cars = in_range;
    for (GroundTruth& g : turned_cars) g.box = turn_quarters(g.box, 2);
    recall(turned_cars, surround.detect(behind), &found_behind);
  }
  ASSERT_GT(ahead, 0);
  const double share = static_cast<double>(matched) / ahead;
  std::printf(
      "surround: %zu scans, %d of %d front cars ahead (score >= 0.5) matched within 0.3 m and 0.1 rad (%.1f%%)\n",
      scans.size(), matched, ahead, 100 * share);
  EXPECT_GE(share, 0.95);
  EXPECT_EQ(exact_checked, 3);
  if (cars > 0) {
    const double front_recall = 100.0 * found_front / cars, behind_recall = 100.0 * found_behind / cars;
    std::printf(
        "surround: labelled cars in range %d; recall (BEV IoU >= 0.5) fov=front ahead %.1f%%, fov=full behind "
        "(turned 180, ahead half removed) %.1f%%\n",
        cars, front_recall, behind_recall);
    EXPECT_LE(std::abs(front_recall - behind_recall), 5.0);
    EXPECT_GT(behind_recall, 50.0);  // the cars behind are found, not merely as rarely as ahead
  }
}

}  // namespace voxeld::testing
