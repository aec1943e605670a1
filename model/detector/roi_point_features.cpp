#include "detector/roi_point_features.h"

#include <algorithm>
#include <cmath>
#include <unordered_map>

#include "common/error.h"

namespace voxeld {
namespace {

constexpr double kBucket = 2.0;  // metres: the points bucketed by (frame, x, y) cells this wide

uint64_t bucket_key(int64_t frame, int64_t bx, int64_t by) {
  return (static_cast<uint64_t>(frame) << 40) ^ (static_cast<uint64_t>(bx + (1 << 19)) << 20) ^
         static_cast<uint64_t>(by + (1 << 19));
}

}  // namespace

std::vector<float> roi_point_features(const float* points, int64_t n, const std::vector<Box3D>& rois,
                                      const std::vector<int64_t>& roi_frame, int grid) {
  if (grid < 1) throw invalid_input("roi_point_features: the grid must be at least 1");
  if (roi_frame.size() != rois.size()) throw invalid_input("roi_point_features: one frame a RoI");
  const int64_t cells = static_cast<int64_t>(grid) * grid * grid;
  std::vector<float> out(rois.size() * static_cast<size_t>(cells) * kRoiPointFeatures, 0.0f);
  std::unordered_map<uint64_t, std::vector<int64_t>> buckets;
  for (int64_t i = 0; i < n; ++i) {
    const float* p = points + i * 4;
    buckets[bucket_key(static_cast<int64_t>(p[0]), static_cast<int64_t>(std::floor(p[1] / kBucket)),
                       static_cast<int64_t>(std::floor(p[2] / kBucket)))]
        .push_back(i);
  }
  std::vector<int> count(static_cast<size_t>(cells));
  std::vector<double> sum(static_cast<size_t>(cells) * 3);
  for (size_t r = 0; r < rois.size(); ++r) {
    const Box3D& b = rois[r];
    std::fill(count.begin(), count.end(), 0);
    std::fill(sum.begin(), sum.end(), 0.0);
    const double c = std::cos(b.heading), s = std::sin(b.heading), reach = 0.5 * std::hypot(b.dx, b.dy);
    const double size[3] = {b.dx, b.dy, b.dz};
    const auto lo = [](double v) { return static_cast<int64_t>(std::floor(v / kBucket)); };
    for (int64_t bx = lo(b.x - reach); bx <= lo(b.x + reach); ++bx)
      for (int64_t by = lo(b.y - reach); by <= lo(b.y + reach); ++by) {
        const auto it = buckets.find(bucket_key(roi_frame[r], bx, by));
        if (it == buckets.end()) continue;
        for (const int64_t i : it->second) {
          const float* p = points + i * 4;
          const double x = p[1] - b.x, y = p[2] - b.y;
          const double local[3] = {c * x + s * y, -s * x + c * y, p[3] - b.z};
          int index[3];
          bool inside = true;
          for (int a = 0; a < 3 && inside; ++a) {
            const double u = local[a] / size[a] + 0.5;  // [0, 1) inside the box
            inside = u >= 0 && u < 1;
            index[a] = std::min(grid - 1, static_cast<int>(u * grid));
          }
          if (!inside) continue;
          const size_t cell = static_cast<size_t>((index[0] * grid + index[1]) * grid + index[2]);
          ++count[cell];
          for (int a = 0; a < 3; ++a) {
            const double centre = ((index[a] + 0.5) / grid - 0.5) * size[a];
            sum[cell * 3 + static_cast<size_t>(a)] += (local[a] - centre) / (size[a] / grid);
          }
        }
      }
    float* f = out.data() + r * static_cast<size_t>(cells) * kRoiPointFeatures;
    for (size_t cell = 0; cell < static_cast<size_t>(cells); ++cell) {
      if (count[cell] == 0) continue;
      f[cell * kRoiPointFeatures] = static_cast<float>(std::log1p(count[cell]));
      for (size_t a = 0; a < 3; ++a)
        f[cell * kRoiPointFeatures + 1 + a] = static_cast<float>(sum[cell * 3 + a] / count[cell]);
    }
  }
  return out;
}

}  // namespace voxeld
