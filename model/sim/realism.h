// How close SynthKITTI comes to real KITTI scans, measured on figures both share: points a frame, points a
// ring, the range and reflectance histograms, and LiDAR points on a car as a function of its distance.
#pragma once

#include <array>
#include <string>
#include <vector>

#include "io/point_cloud.h"
#include "kitti/calib.h"
#include "kitti/label.h"

namespace voxeld::sim {

struct CloudStats {
  static constexpr int kRings = 64;
  static constexpr int kRangeBins = 9;         // 10 m bins, the last is 80 m and beyond
  static constexpr int kReflectanceBins = 10;  // 0.1 wide
  static constexpr int kCarBins = 6;           // 0-10, 10-20, 20-30, 30-40, 40-60, 60-80 m

  int frames = 0;
  int frames_with_rings = 0;  // frames whose scan order split into exactly 64 rings
  double points = 0;
  std::array<double, kRings> ring_points{};
  std::array<double, kRangeBins> range_points{};
  std::array<double, kReflectanceBins> reflectance_points{};
  std::array<double, kCarBins> car_points{};
  std::array<int, kCarBins> cars{};
  std::array<double, kCarBins> visible_car_points{};  // occlusion level 0 only
  std::array<int, kCarBins> visible_cars{};

  // Cars are the labels of type Car; their boxes are converted with `calib`.
  void add_frame(const PointCloud& cloud, const std::vector<KittiObject>& labels, const Calibration& calib);

  double points_per_frame() const { return frames ? points / frames : 0; }
  double points_per_ring(int ring) const;
  double range_fraction(int bin) const { return points > 0 ? range_points[static_cast<size_t>(bin)] / points : 0; }
  double reflectance_fraction(int bin) const;
  double car_points_mean(int bin) const;
  double visible_car_points_mean(int bin) const;
};

// Splits a scan into rings at each azimuth wrap (KITTI stores points laser by laser, azimuth increasing).
std::vector<int> ring_starts(const PointCloud& cloud);

// A side-by-side table: figure, real, synthetic, gap in percent; `worst_gap` gets the largest gap of the
// headline figures.
std::string compare_stats(const CloudStats& real, const CloudStats& synthetic, double* worst_gap = nullptr);

}  // namespace voxeld::sim
