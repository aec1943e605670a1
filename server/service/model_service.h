// The served model: loaded, warmed up, swapped atomically (the old model serves until the new one is ready), and
// owned by one worker thread fed through a bounded queue, so HTTP threads parse, enqueue, wait and format.
#pragma once

#include <condition_variable>
#include <deque>
#include <functional>
#include <future>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "kitti/calib.h"
#include "net/detector.h"
#include "net/surround.h"
#include "service/metrics.h"

namespace voxeld::service {

struct ModelInfo {
  std::string path;
  std::string checksum;  // FNV-1a 64 of the checkpoint file, hex
  std::string config_name;
  std::string config_text;
  std::vector<std::string> classes;
  std::array<double, 6> point_range{};
  SurroundGeometry surround;  // fov=full: each sector's grid and the range covered all around
  std::string notes;
  int epoch = 0;
};

struct DetectJob {
  PointCloud points;                     // as uploaded
  std::optional<Calibration> calib;      // fov=front: crops to the camera; either: adds camera-frame fields
  DetectOptions options;                 // score threshold and NMS IoU; negative: the model's
  FieldOfView fov = FieldOfView::Front;  // full: the scan's four sectors (net/surround.h), one request a pass
  std::vector<std::string> classes;      // keep only these labels; empty: all
};

struct DetectOutcome {
  std::vector<Detection> detections;
  StageTimes times;    // of the forward pass that held this request
  int batch_size = 1;  // requests in that pass
  std::string model_checksum;
};

class ModelService {
 public:
  // max_batch: queued requests the worker takes into one forward pass (1: one at a time).
  // device: where every loaded model runs ("cpu", "cuda[:N]", Detector::set_device).
  ModelService(Metrics& metrics, int queue_capacity, int max_batch = 1, std::string device = "cpu");
  ~ModelService();

  // Loads and warms up a checkpoint, then swaps it in. Throws voxeld::Error; the old model keeps serving.
  void load(const std::string& path);
  bool ready() const;
  std::optional<ModelInfo> info() const;

  // Queues a detection; throws ApiError(Unavailable) when no model is loaded or the queue is full.
  std::future<DetectOutcome> submit(DetectJob job);
  int queue_depth() const;

 private:
  void worker();
  Metrics& metrics_;
  const int capacity_;
  const int max_batch_;
  const std::string device_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<std::pair<DetectJob, std::promise<DetectOutcome>>> queue_;
  std::shared_ptr<Detector> detector_;
  // fov=full: the same weights on the sectors' wider grid, built on the first such request (its own copy of the
  // weights and voxel grid: memory only where used); reset when another model is loaded.
  std::shared_ptr<SurroundDetector> surround_;
  std::shared_ptr<SurroundDetector> surround_for(const std::shared_ptr<Detector>& detector);
  std::optional<ModelInfo> info_;
  bool stopping_ = false;
  std::thread thread_;
};

std::string file_checksum(const std::string& path);

}  // namespace voxeld::service
