// The served models, each under a name: loaded and warmed up beside the others, swapped atomically (a name's old
// model serves until the new one is ready), unloaded while requests to the others go on. One worker thread owns the
// forward passes, fed through one bounded queue, so the compute threads are never split between models and HTTP
// threads only parse, enqueue, wait and format. A pass batches queued requests to the same model.
#pragma once

#include <condition_variable>
#include <deque>
#include <functional>
#include <future>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "http/api_error.h"
#include "kitti/calib.h"
#include "net/detector.h"
#include "net/surround.h"
#include "service/metrics.h"

namespace voxeld::service {

struct ModelInfo {
  std::string name;  // what requests name it by (?model=NAME)
  bool is_default = false;
  std::string path;
  std::string checksum;  // FNV-1a 64 of the checkpoint file, hex
  std::string config_name;
  std::string config_text;
  std::vector<std::string> classes;
  std::array<double, 6> point_range{};
  SurroundGeometry surround;  // fov=full: each sector's grid and the range covered all around
  std::string notes;
  int epoch = 0;
  int64_t parameters = 0;
  int ensemble_size = 1;     // models whose boxes are fused (Detector::ensemble); config_* are the first's
  int64_t weight_bytes = 0;  // the float32 weights in memory (the sector detector, once built, holds a copy)
  bool surround_built = false;
};

struct DetectJob {
  std::string model;                     // the served model's name; empty: the default model
  PointCloud points;                     // as uploaded
  std::optional<Calibration> calib;      // fov=front: crops to the camera; either: adds camera-frame fields
  DetectOptions options;                 // score threshold and NMS IoU; negative: the model's
  FieldOfView fov = FieldOfView::Front;  // full: the scan's four sectors (net/surround.h), one request a pass
  std::vector<std::string> classes;      // keep only these labels; empty: all
};

// What a request takes of the detection queue's capacity, in front-view detections: fov=full is four sectors and
// the test-time flip two views each (one 1 M-point cloud with both once cost 40 front requests' time).
int detection_cost(const DetectJob& job);

struct DetectOutcome {
  std::vector<Detection> detections;
  StageTimes times;    // of the forward pass that held this request
  int batch_size = 1;  // requests in that pass
  std::string model_name, model_checksum;
};

class ModelService {
 public:
  // max_batch: queued requests the worker takes into one forward pass (1: one at a time).
  // device: where every loaded model runs ("cpu", "cuda[:N]", Detector::set_device).
  ModelService(Metrics& metrics, int queue_capacity, int max_batch = 1, std::string device = "cpu");
  ~ModelService();

  // Loads and warms up a checkpoint, then serves it as `name`, replacing the model of that name if there is one;
  // the first model loaded, or one loaded with make_default, becomes the default. Throws voxeld::Error; whatever
  // was served keeps serving. Returns the model's info.
  ModelInfo load(const std::string& name, const std::string& path, bool make_default = false);
  // Requests already queued for it are still answered by it; the default passes to the oldest other model.
  // Throws NotFound for a name not loaded and Conflict (ApiError) for the last model.
  void unload(const std::string& name);
  bool ready() const;  // a model is loaded
  // The model of that name, the default one for an empty name; nullopt when there is none.
  std::optional<ModelInfo> info(const std::string& name = "") const;
  std::vector<ModelInfo> list() const;  // by name
  std::string default_name() const;
  // The model of that name (the default for ""); ApiError NotFound naming the loaded models when there is none,
  // Unavailable when none is loaded at all.
  ModelInfo require(const std::string& name) const;

  // Queues a detection; throws ApiError: Unavailable when no model is loaded or the queue is full, NotFound for a
  // model name not loaded.
  std::future<DetectOutcome> submit(DetectJob job);
  int queue_depth() const;

 private:
  struct Served {
    ModelInfo info;
    std::shared_ptr<Detector> detector;
    // fov=full: the same weights on the sectors' wider grid, built on the first such request (its own copy of
    // the weights and voxel grid: memory only where used). Guarded by the service's mutex.
    std::shared_ptr<SurroundDetector> surround;
    long sequence = 0;  // load order: the default passes to the oldest
  };
  struct Queued {
    DetectJob job;
    std::shared_ptr<Served> model;  // resolved at submit: a request is answered by the model it was queued for
    std::promise<DetectOutcome> promise;
    int cost = 1;  // detection_cost(job): what it takes of the queue's capacity
  };
  void worker();
  void run_batch(const std::shared_ptr<Served>& model, std::vector<Queued>& items);
  std::shared_ptr<SurroundDetector> surround_for(const std::shared_ptr<Served>& model);
  std::shared_ptr<Served> find_locked(const std::string& name) const;
  http::ApiError not_loaded_locked(const std::string& name) const;  // the 404 that names the loaded models
  ModelInfo info_locked(const Served& model) const;                 // its info with the service's own state
  Metrics& metrics_;
  const int capacity_;
  const int max_batch_;
  const std::string device_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<Queued> queue_;
  int queued_cost_ = 0;  // the queue's requests by their cost
  std::map<std::string, std::shared_ptr<Served>> models_;
  std::string default_;
  long loads_ = 0;
  bool stopping_ = false;
  std::thread thread_;
};

std::string file_checksum(const std::string& path);

// A served model's name: 1 to 64 of A-Z a-z 0-9 . _ -, not "current" or "load" (routes of their own). Throws
// InvalidInput naming what is wrong.
void check_model_name(const std::string& name);
// "NAME=PATH", or a bare PATH named by its file's stem (model/zoo/cpu_real_roi.ckpt -> cpu_real_roi).
std::pair<std::string, std::string> parse_model_spec(const std::string& spec);

}  // namespace voxeld::service
