// Surround detection (fov=full): a 360-degree scan detected as four quarter-turn sectors by one model, the boxes
// turned back into the sensor's frame and merged across the seams (detector/surround.h has the geometry).
// Torch-free at its interface, like net/detector.h.
#pragma once

#include <memory>
#include <vector>

#include "detector/surround.h"
#include "net/detector.h"

namespace voxeld {

struct SurroundOptions {
  double margin = 2.0;     // metres of points kept beyond each side of a sector's wedge
  double tolerance = 1.0;  // metres beyond its wedge a sector's box centre may lie and still be kept
  // The four sectors through the network as one batch of 4 (one pass) rather than one by one: measured faster
  // (voxeld_detector_bench --benchmark_filter=Surround).
  bool batched = true;
};

class SurroundDetector {
 public:
  // Copies the model's weights onto the sectors' wider grid (Detector::with_point_range); the model itself is only
  // read here and may be freed afterwards.
  explicit SurroundDetector(const Detector& model, const SurroundOptions& options = {});

  // Boxes all around the sensor, in the scan's LiDAR frame. `scan` is the whole cloud (no crop to a camera);
  // times are the sum over the sectors, the seams' merge counted in postprocess.
  std::vector<Detection> detect(const PointCloud& scan, StageTimes* times = nullptr, const DetectOptions& options = {});

  const SurroundGeometry& geometry() const { return geometry_; }
  // The sectors' geometry a model would get, without copying its weights.
  static SurroundGeometry geometry_for(const DetectorConfig& model, const SurroundOptions& options = {});
  const DetectorConfig& sector_config() const { return sectors_->config(); }

 private:
  SurroundOptions options_;
  SurroundGeometry geometry_;
  std::unique_ptr<Detector> sectors_;
};

}  // namespace voxeld
