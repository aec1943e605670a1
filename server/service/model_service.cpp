#include "service/model_service.h"

#include <algorithm>
#include <cstdio>
#include <exception>
#include <fstream>

#include "common/error.h"
#include "detector/sample.h"
#include "http/api_error.h"

namespace voxeld::service {

std::string file_checksum(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  uint64_t h = 1469598103934665603ULL;
  char buffer[1 << 16];
  while (in.read(buffer, sizeof(buffer)) || in.gcount() > 0) {
    for (std::streamsize i = 0; i < in.gcount(); ++i)
      h = (h ^ static_cast<unsigned char>(buffer[i])) * 1099511628211ULL;
  }
  char hex[17];
  std::snprintf(hex, sizeof(hex), "%016llx", static_cast<unsigned long long>(h));
  return hex;
}

ModelService::ModelService(Metrics& metrics, int capacity, int max_batch, std::string device)
    : metrics_(metrics), capacity_(capacity), max_batch_(std::max(1, max_batch)), device_(std::move(device)) {
  thread_ = std::thread([this] { worker(); });
}

ModelService::~ModelService() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stopping_ = true;
  }
  wake_.notify_all();
  thread_.join();
}

void ModelService::load(const std::string& path) {
  CheckpointMeta meta;
  std::shared_ptr<Detector> detector = Detector::load(path, &meta);
  detector->set_device(device_);
  // Warm-up: oneDNN builds its kernels on the first pass; readiness waits for it.
  PointCloud warm(1000, 4);
  for (int i = 0; i < warm.rows(); ++i) warm.row(i) << 5.0f + i * 0.04f, (i % 40) * 0.2f - 4.0f, -1.0f, 0.3f;
  detector->detect(warm);
  ModelInfo info;
  info.path = path;
  info.checksum = file_checksum(path);
  info.config_name = detector->config().name;
  info.config_text = format_config(detector->config());
  for (const auto& c : detector->config().classes) info.classes.push_back(c.name);
  info.point_range = detector->config().point_range;
  info.surround = SurroundDetector::geometry_for(detector->config());
  info.notes = meta.notes;
  info.epoch = meta.epoch;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    detector_ = std::move(detector);
    surround_.reset();  // built on the new model's first fov=full request
    info_ = info;
  }
  metrics_.set_model(info.config_name, info.checksum);
}

bool ModelService::ready() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return detector_ != nullptr;
}

std::optional<ModelInfo> ModelService::info() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return info_;
}

int ModelService::queue_depth() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return static_cast<int>(queue_.size());
}

std::future<DetectOutcome> ModelService::submit(DetectJob job) {
  std::promise<DetectOutcome> promise;
  auto future = promise.get_future();
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (!detector_) throw http::ApiError(http::ErrorType::Unavailable, "no model loaded yet");
    if (static_cast<int>(queue_.size()) >= capacity_) {
      throw http::ApiError(http::ErrorType::Unavailable,
                           "detection queue full (" + std::to_string(capacity_) + " waiting); retry later", 1);
    }
    queue_.emplace_back(std::move(job), std::move(promise));
    metrics_.set_queue_depth(static_cast<int>(queue_.size()));
  }
  wake_.notify_one();
  return future;
}

void ModelService::worker() {
  while (true) {
    std::vector<std::pair<DetectJob, std::promise<DetectOutcome>>> items;
    std::shared_ptr<Detector> detector;
    std::shared_ptr<SurroundDetector> surround;
    std::string checksum;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (queue_.empty()) return;  // stopping and drained
      while (!queue_.empty() && static_cast<int>(items.size()) < max_batch_) {
        items.push_back(std::move(queue_.front()));
        queue_.pop_front();
      }
      metrics_.set_queue_depth(static_cast<int>(queue_.size()));
      detector = detector_;
      surround = surround_;
      checksum = info_ ? info_->checksum : "";
    }
    // fov=front requests share one forward pass; a fov=full request is a batch of its own four sectors. A failure
    // fails the requests it belongs to, not the others of the batch.
    std::vector<std::vector<Detection>> results(items.size());
    std::vector<StageTimes> times(items.size());
    std::vector<std::exception_ptr> errors(items.size());
    std::vector<size_t> front;
    try {
      std::vector<PointCloud> points;
      std::vector<const PointCloud*> clouds;
      std::vector<DetectOptions> options;
      points.reserve(items.size());
      for (size_t i = 0; i < items.size(); ++i) {
        const DetectJob& job = items[i].first;
        if (job.fov != FieldOfView::Front) continue;
        points.push_back(crop_points(job.points, job.calib, std::nullopt, detector->config()));
        options.push_back(job.options);
        front.push_back(i);
      }
      for (const PointCloud& p : points) clouds.push_back(&p);
      if (!clouds.empty()) {
        StageTimes t;
        std::vector<std::vector<Detection>> found = detector->detect_batch(clouds, options, &t);
        metrics_.observe_detection(t);
        for (size_t j = 0; j < front.size(); ++j) results[front[j]] = std::move(found[j]), times[front[j]] = t;
      }
    } catch (...) {
      for (size_t i : front) errors[i] = std::current_exception();
    }
    for (size_t i = 0; i < items.size(); ++i) {
      const DetectJob& job = items[i].first;
      if (job.fov != FieldOfView::Full) continue;
      try {
        if (!surround) surround = surround_for(detector);
        results[i] = surround->detect(job.points, &times[i], job.options);
        metrics_.observe_detection(times[i]);
      } catch (...) {
        errors[i] = std::current_exception();
      }
    }
    for (size_t i = 0; i < items.size(); ++i) {
      if (errors[i]) {
        items[i].second.set_exception(errors[i]);
        continue;
      }
      const DetectJob& job = items[i].first;
      DetectOutcome outcome;
      outcome.detections = std::move(results[i]);
      outcome.times = times[i];
      outcome.batch_size = job.fov == FieldOfView::Full ? 1 : static_cast<int>(front.size());
      if (!job.classes.empty()) {
        auto& d = outcome.detections;
        d.erase(std::remove_if(d.begin(), d.end(),
                               [&](const Detection& x) {
                                 return std::find(job.classes.begin(), job.classes.end(), x.label) == job.classes.end();
                               }),
                d.end());
      }
      outcome.model_checksum = checksum;
      items[i].second.set_value(std::move(outcome));
    }
  }
}

std::shared_ptr<SurroundDetector> ModelService::surround_for(const std::shared_ptr<Detector>& detector) {
  std::shared_ptr<SurroundDetector> built;
  try {
    built = std::make_shared<SurroundDetector>(*detector);
  } catch (const std::exception& e) {
    throw Error(Error::Kind::Unsupported,
                std::string("fov=full: this model's sectors do not fit its network (") + e.what() + ")");
  }
  std::lock_guard<std::mutex> lock(mutex_);
  if (detector_ == detector) surround_ = built;  // kept for the next request unless another model came in meanwhile
  return built;
}

}  // namespace voxeld::service
