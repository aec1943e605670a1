#include "service/model_service.h"

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <fstream>

#include "common/error.h"
#include "common/text.h"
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

void check_model_name(const std::string& name) {
  const auto allowed = [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-';
  };
  if (name.empty() || name.size() > 64 || !std::all_of(name.begin(), name.end(), allowed))
    throw invalid_input("model name '" + name + "': use 1 to 64 of A-Z a-z 0-9 . _ -");
  // A name is also a path segment (/v1/models/NAME) and an argument: no '.', '..' or one a shell reads as an option.
  if (!std::isalnum(static_cast<unsigned char>(name[0])))
    throw invalid_input("model name '" + name + "': must start with a letter or a digit");
  if (name == "current" || name == "load") throw invalid_input("model name '" + name + "' is reserved (a route)");
}

std::pair<std::string, std::string> parse_model_spec(const std::string& spec) {
  const size_t eq = spec.find('=');
  std::pair<std::string, std::string> out;
  if (eq == std::string::npos || spec.substr(0, eq).find('/') != std::string::npos) {  // a path holding an =
    out = {std::filesystem::path(spec).stem().string(), spec};
  } else {
    out = {spec.substr(0, eq), spec.substr(eq + 1)};
  }
  if (out.second.empty()) throw invalid_input("--model '" + spec + "': no checkpoint path");
  check_model_name(out.first);
  return out;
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

ModelInfo ModelService::load(const std::string& name, const std::string& path, bool make_default) {
  CheckpointMeta meta;
  std::shared_ptr<Detector> detector = Detector::load(path, &meta);
  detector->set_device(device_);
  // Warm-up: oneDNN builds its kernels on the first pass; the model is served only after it.
  PointCloud warm(1000, 4);
  for (int i = 0; i < warm.rows(); ++i) warm.row(i) << 5.0f + i * 0.04f, (i % 40) * 0.2f - 4.0f, -1.0f, 0.3f;
  detector->detect(warm);
  auto served = std::make_shared<Served>();
  ModelInfo& info = served->info;
  info.name = name;
  info.path = path;
  info.checksum = file_checksum(path);
  info.config_name = detector->config().name;
  info.config_text = format_config(detector->config());
  for (const auto& c : detector->config().classes) info.classes.push_back(c.name);
  info.point_range = detector->config().point_range;
  info.surround = SurroundDetector::geometry_for(detector->config());
  info.notes = meta.notes;
  info.epoch = meta.epoch;
  info.parameters = detector->parameter_count();
  info.ensemble_size = detector->ensemble_size();
  info.weight_bytes = info.parameters * static_cast<int64_t>(sizeof(float));
  served->detector = std::move(detector);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    served->sequence = ++loads_;
    const auto old = models_.find(name);
    if (old != models_.end()) served->sequence = old->second->sequence;  // a replacement keeps its place
    models_[name] = served;
    if (default_.empty() || make_default) default_ = name;
    info.is_default = default_ == name;
  }
  metrics_.set_model(name, info.config_name, info.checksum);
  return info;
}

void ModelService::unload(const std::string& name) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (models_.count(name) == 0) throw not_loaded_locked(name);
    if (models_.size() == 1)
      throw http::ApiError(http::ErrorType::Conflict,
                           "'" + name + "' is the only model loaded: load another before unloading it");
    models_.erase(name);
    if (default_ == name) {
      const auto oldest = std::min_element(models_.begin(), models_.end(), [](const auto& a, const auto& b) {
        return a.second->sequence < b.second->sequence;
      });
      default_ = oldest->first;
    }
  }
  metrics_.remove_model(name);
}

std::shared_ptr<ModelService::Served> ModelService::find_locked(const std::string& name) const {
  const auto it = models_.find(name.empty() ? default_ : name);
  return it == models_.end() ? nullptr : it->second;
}

http::ApiError ModelService::not_loaded_locked(const std::string& name) const {
  std::vector<std::string> names;
  for (const auto& [n, m] : models_) names.push_back(n);
  return http::ApiError(http::ErrorType::NotFound, "no model '" + name + "' is loaded (loaded: " +
                                                       (names.empty() ? "none" : text::join(names)) + ")");
}

ModelInfo ModelService::info_locked(const Served& model) const {
  ModelInfo info = model.info;
  info.is_default = info.name == default_;
  info.surround_built = model.surround != nullptr;
  return info;
}

bool ModelService::ready() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return !models_.empty();
}

std::optional<ModelInfo> ModelService::info(const std::string& name) const {
  std::lock_guard<std::mutex> lock(mutex_);
  const auto m = find_locked(name);
  if (!m) return std::nullopt;
  return info_locked(*m);
}

std::vector<ModelInfo> ModelService::list() const {
  std::vector<ModelInfo> out;
  std::lock_guard<std::mutex> lock(mutex_);
  for (const auto& [name, m] : models_) out.push_back(info_locked(*m));
  return out;
}

std::string ModelService::default_name() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return default_;
}

ModelInfo ModelService::require(const std::string& name) const {
  std::lock_guard<std::mutex> lock(mutex_);
  if (models_.empty()) throw http::ApiError(http::ErrorType::Unavailable, "no model loaded yet");
  const auto m = find_locked(name);
  if (!m) throw not_loaded_locked(name);
  return info_locked(*m);
}

int ModelService::queue_depth() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return static_cast<int>(queue_.size());
}

int detection_cost(const DetectJob& job) {
  return (job.fov == FieldOfView::Full ? 4 : 1) * (job.options.test_time_flip ? 2 : 1);
}

std::future<DetectOutcome> ModelService::submit(DetectJob job) {
  std::promise<DetectOutcome> promise;
  auto future = promise.get_future();
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (models_.empty()) throw http::ApiError(http::ErrorType::Unavailable, "no model loaded yet");
    std::shared_ptr<Served> model = find_locked(job.model);
    if (!model) throw not_loaded_locked(job.model);
    // A request dearer than the whole capacity still runs alone.
    const int cost = detection_cost(job);
    if (queued_cost_ + cost > capacity_ && !queue_.empty()) {
      throw http::ApiError(http::ErrorType::Unavailable,
                           "detection queue full (" + std::to_string(queued_cost_) + " of " +
                               std::to_string(capacity_) + " detections waiting; this request counts as " +
                               std::to_string(cost) + "); retry later",
                           1);
    }
    queued_cost_ += cost;
    queue_.push_back({std::move(job), std::move(model), std::move(promise), cost});
    metrics_.set_queue_depth(static_cast<int>(queue_.size()));
  }
  wake_.notify_one();
  return future;
}

void ModelService::worker() {
  while (true) {
    std::vector<Queued> items;
    std::shared_ptr<Served> model;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (queue_.empty()) return;  // stopping and drained
      // The oldest request, and the queued requests to the same model behind it up to max_batch: the oldest
      // always goes first, so no model's requests wait behind another's batch for long.
      model = queue_.front().model;
      for (auto it = queue_.begin(); it != queue_.end() && static_cast<int>(items.size()) < max_batch_;) {
        if (it->model == model) {
          queued_cost_ -= it->cost;
          items.push_back(std::move(*it));
          it = queue_.erase(it);
        } else {
          ++it;
        }
      }
      metrics_.set_queue_depth(static_cast<int>(queue_.size()));
    }
    run_batch(model, items);
  }
}

void ModelService::run_batch(const std::shared_ptr<Served>& model, std::vector<Queued>& items) {
  Detector& detector = *model->detector;
  const std::string& name = model->info.name;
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
      const DetectJob& job = items[i].job;
      if (job.fov != FieldOfView::Front) continue;
      points.push_back(crop_points(job.points, job.calib, std::nullopt, detector.config()));
      options.push_back(job.options);
      front.push_back(i);
    }
    for (const PointCloud& p : points) clouds.push_back(&p);
    if (!clouds.empty()) {
      StageTimes t;
      std::vector<std::vector<Detection>> found = detector.detect_batch(clouds, options, &t);
      metrics_.observe_detection(name, t, static_cast<int>(clouds.size()));
      for (size_t j = 0; j < front.size(); ++j) results[front[j]] = std::move(found[j]), times[front[j]] = t;
    }
  } catch (...) {
    for (size_t i : front) errors[i] = std::current_exception();
  }
  for (size_t i = 0; i < items.size(); ++i) {
    const DetectJob& job = items[i].job;
    if (job.fov != FieldOfView::Full) continue;
    try {
      results[i] = surround_for(model)->detect(job.points, &times[i], job.options);
      metrics_.observe_detection(name, times[i], 1);
    } catch (...) {
      errors[i] = std::current_exception();
    }
  }
  for (size_t i = 0; i < items.size(); ++i) {
    if (errors[i]) {
      items[i].promise.set_exception(errors[i]);
      continue;
    }
    const DetectJob& job = items[i].job;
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
    outcome.model_name = name;
    outcome.model_checksum = model->info.checksum;
    items[i].promise.set_value(std::move(outcome));
  }
}

std::shared_ptr<SurroundDetector> ModelService::surround_for(const std::shared_ptr<Served>& model) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (model->surround) return model->surround;
  }
  std::shared_ptr<SurroundDetector> built;
  try {
    built = std::make_shared<SurroundDetector>(*model->detector);
  } catch (const std::exception& e) {
    throw Error(Error::Kind::Unsupported,
                std::string("fov=full: this model's sectors do not fit its network (") + e.what() + ")");
  }
  std::lock_guard<std::mutex> lock(mutex_);
  model->surround = built;  // only the worker builds: kept with its model for the next request
  return built;
}

}  // namespace voxeld::service
