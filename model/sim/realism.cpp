#include "sim/realism.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "kitti/camera_geometry.h"

namespace voxeld::sim {

namespace {

constexpr double kCarBinEdges[CloudStats::kCarBins + 1] = {0, 10, 20, 30, 40, 60, 80};

}  // namespace

std::vector<int> ring_starts(const PointCloud& cloud) {
  std::vector<int> starts = {0};
  double previous = 0;
  int since = 0;
  for (Eigen::Index i = 0; i < cloud.rows(); ++i) {
    const double az = std::atan2(cloud(i, 1), cloud(i, 0));
    // Within a ring the azimuth only crosses from negative to non-negative at its seam (0); the jump guard
    // excludes the +-pi wrap, the count guard jitter at the seam.
    if (i > 0 && previous < 0 && az >= 0 && az - previous < M_PI && since > 200) {
      starts.push_back(static_cast<int>(i));
      since = 0;
    }
    previous = az;
    ++since;
  }
  return starts;
}

void CloudStats::add_frame(const PointCloud& cloud, const std::vector<KittiObject>& labels, const Calibration& calib) {
  ++frames;
  points += static_cast<double>(cloud.rows());
  const std::vector<int> starts = ring_starts(cloud);
  if (starts.size() == kRings) {
    ++frames_with_rings;
    for (size_t r = 0; r < starts.size(); ++r) {
      const int end = r + 1 < starts.size() ? starts[r + 1] : static_cast<int>(cloud.rows());
      ring_points[r] += end - starts[r];
    }
  }
  for (Eigen::Index i = 0; i < cloud.rows(); ++i) {
    const double range = std::hypot(cloud(i, 0), cloud(i, 1));
    range_points[static_cast<size_t>(std::min(kRangeBins - 1, static_cast<int>(range / 10)))] += 1;
    reflectance_points[static_cast<size_t>(std::clamp(static_cast<int>(cloud(i, 3) * 10), 0, kReflectanceBins - 1))] +=
        1;
  }
  for (const KittiObject& o : labels) {
    if (o.type != "Car") continue;
    const Box3D box = camera_to_lidar_box(o.box, calib);
    const double distance = std::hypot(box.x, box.y);
    for (int b = 0; b < kCarBins; ++b) {
      if (distance >= kCarBinEdges[b] && distance < kCarBinEdges[b + 1]) {
        const int n = count_points_in_box(box, cloud);
        car_points[static_cast<size_t>(b)] += n;
        ++cars[static_cast<size_t>(b)];
        if (o.occluded == 0) {
          visible_car_points[static_cast<size_t>(b)] += n;
          ++visible_cars[static_cast<size_t>(b)];
        }
      }
    }
  }
}

double CloudStats::points_per_ring(int ring) const {
  return frames_with_rings ? ring_points[static_cast<size_t>(ring)] / frames_with_rings : 0;
}

double CloudStats::reflectance_fraction(int bin) const {
  return points > 0 ? reflectance_points[static_cast<size_t>(bin)] / points : 0;
}

double CloudStats::car_points_mean(int bin) const {
  return cars[static_cast<size_t>(bin)] ? car_points[static_cast<size_t>(bin)] / cars[static_cast<size_t>(bin)] : 0;
}

double CloudStats::visible_car_points_mean(int bin) const {
  const size_t b = static_cast<size_t>(bin);
  return visible_cars[b] ? visible_car_points[b] / visible_cars[b] : 0;
}

std::string compare_stats(const CloudStats& real, const CloudStats& syn, double* worst_gap) {
  std::string out;
  char line[160];
  double worst = 0;
  auto row = [&](const std::string& name, double a, double b, bool headline, const char* fmt = "%10.1f") {
    const double gap = a != 0 ? 100.0 * (b - a) / a : 0.0;
    char va[32], vb[32];
    std::snprintf(va, sizeof(va), fmt, a);
    std::snprintf(vb, sizeof(vb), fmt, b);
    std::snprintf(line, sizeof(line), "%-34s %12s %12s %+9.1f%%%s\n", name.c_str(), va, vb, gap,
                  headline && std::abs(gap) > 25 ? "  > 25%" : "");
    if (headline) worst = std::max(worst, std::abs(gap));
    out += line;
  };
  std::snprintf(line, sizeof(line), "%-34s %12s %12s %10s\n", "figure", "real", "synthetic", "gap");
  out += line;
  std::snprintf(line, sizeof(line), "%-34s %12d %12d\n", "frames", real.frames, syn.frames);
  out += line;
  row("points a frame", real.points_per_frame(), syn.points_per_frame(), true);
  // Rings in groups of 8 (upper block 0-31, lower block 32-63).
  for (int g = 0; g < CloudStats::kRings; g += 8) {
    double a = 0, b = 0;
    for (int r = g; r < g + 8; ++r) a += real.points_per_ring(r) / 8, b += syn.points_per_ring(r) / 8;
    row("points a ring, rings " + std::to_string(g) + "-" + std::to_string(g + 7), a, b, true);
  }
  for (int bin = 0; bin < CloudStats::kRangeBins; ++bin) {
    const std::string name = bin + 1 < CloudStats::kRangeBins
                                 ? "range " + std::to_string(bin * 10) + "-" + std::to_string(bin * 10 + 10) + " m (%)"
                                 : "range >= 80 m (%)";
    // Headline only where a bin holds at least 2% of the real points: tiny bins swing wildly.
    row(name, 100 * real.range_fraction(bin), 100 * syn.range_fraction(bin), real.range_fraction(bin) >= 0.02,
        "%10.2f");
  }
  for (int bin = 0; bin < CloudStats::kReflectanceBins; ++bin) {
    char name[64];
    std::snprintf(name, sizeof(name), "reflectance %.1f-%.1f (%%)", bin / 10.0, bin / 10.0 + 0.1);
    row(name, 100 * real.reflectance_fraction(bin), 100 * syn.reflectance_fraction(bin),
        real.reflectance_fraction(bin) >= 0.02, "%10.2f");
  }
  static const char* kCarBins[] = {"0-10", "10-20", "20-30", "30-40", "40-60", "60-80"};
  for (int bin = 0; bin < CloudStats::kCarBins; ++bin) {
    char name[80];
    std::snprintf(name, sizeof(name), "points on a car, %s m (n=%d/%d)", kCarBins[bin],
                  real.cars[static_cast<size_t>(bin)], syn.cars[static_cast<size_t>(bin)]);
    row(name, real.car_points_mean(bin), syn.car_points_mean(bin), real.cars[static_cast<size_t>(bin)] >= 5);
  }
  for (int bin = 0; bin < CloudStats::kCarBins; ++bin) {
    char name[80];
    const size_t b = static_cast<size_t>(bin);
    std::snprintf(name, sizeof(name), "  unoccluded cars, %s m (n=%d/%d)", kCarBins[bin], real.visible_cars[b],
                  syn.visible_cars[b]);
    row(name, real.visible_car_points_mean(bin), syn.visible_car_points_mean(bin), false);
  }
  if (worst_gap) *worst_gap = worst;
  std::snprintf(line, sizeof(line), "largest gap of the headline figures: %.1f%% (aim: within 25%%)\n", worst);
  out += line;
  return out;
}

}  // namespace voxeld::sim
