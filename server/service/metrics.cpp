#include "service/metrics.h"

#include <cstdio>

namespace voxeld::service {

namespace {
// A label value as the text format wants it: backslash, double quote and newline escaped.
std::string label_value(const std::string& v) {
  std::string out;
  for (char c : v) {
    if (c == '\\' || c == '"') out += '\\';
    if (c == '\n') {
      out += "\\n";
      continue;
    }
    out += c;
  }
  return out;
}
}  // namespace

void Metrics::Histogram::observe(double seconds) {
  for (size_t i = 0; i < kBuckets.size(); ++i)
    if (seconds <= kBuckets[i]) ++counts[i];
  ++count;
  sum += seconds;
}

void Metrics::count_request(const std::string& route, int status, double seconds) {
  std::lock_guard<std::mutex> lock(mutex_);
  ++requests_[{route, status}];
  request_seconds_[route].observe(seconds);
}

void Metrics::observe_detection(const std::string& model, const StageTimes& t, int requests) {
  std::lock_guard<std::mutex> lock(mutex_);
  for (int i = 0; i < requests; ++i) model_seconds_[model].observe(t.total() / 1000);
  stage_seconds_["voxelize"].observe(t.voxelize / 1000);
  stage_seconds_["vfe"].observe(t.vfe / 1000);
  stage_seconds_["backbone_3d"].observe(t.backbone_3d / 1000);
  stage_seconds_["backbone_2d"].observe(t.backbone_2d / 1000);
  stage_seconds_["dense_head"].observe(t.dense_head / 1000);
  stage_seconds_["roi_head"].observe(t.roi_head / 1000);
  stage_seconds_["postprocess"].observe(t.postprocess / 1000);
  stage_seconds_["total"].observe(t.total() / 1000);
}

void Metrics::set_queue_depth(int depth) {
  std::lock_guard<std::mutex> lock(mutex_);
  queue_depth_ = depth;
}

void Metrics::set_model(const std::string& name, const std::string& config, const std::string& checksum) {
  std::lock_guard<std::mutex> lock(mutex_);
  models_[name] = {config, checksum};
}

void Metrics::remove_model(const std::string& name) {
  std::lock_guard<std::mutex> lock(mutex_);
  models_.erase(name);
}

std::string Metrics::prometheus_text() const {
  std::lock_guard<std::mutex> lock(mutex_);
  std::string out;
  char line[320];
  out +=
      "# HELP voxeld_http_requests_total HTTP requests by route and status.\n# TYPE voxeld_http_requests_total "
      "counter\n";
  for (const auto& [key, n] : requests_) {
    std::snprintf(line, sizeof(line), "voxeld_http_requests_total{route=\"%s\",status=\"%d\"} %ld\n", key.first.c_str(),
                  key.second, n);
    out += line;
  }
  auto histogram = [&](const char* name, const char* help, const char* label,
                       const std::map<std::string, Histogram>& h) {
    out += std::string("# HELP ") + name + " " + help + "\n# TYPE " + name + " histogram\n";
    for (const auto& [key, hist] : h) {
      for (size_t i = 0; i < kBuckets.size(); ++i) {
        std::snprintf(line, sizeof(line), "%s_bucket{%s=\"%s\",le=\"%g\"} %ld\n", name, label, key.c_str(), kBuckets[i],
                      hist.counts[i]);
        out += line;
      }
      std::snprintf(line, sizeof(line),
                    "%s_bucket{%s=\"%s\",le=\"+Inf\"} %ld\n%s_sum{%s=\"%s\"} %.6f\n%s_count{%s=\"%s\"} %ld\n", name,
                    label, key.c_str(), hist.count, name, label, key.c_str(), hist.sum, name, label, key.c_str(),
                    hist.count);
      out += line;
    }
  };
  histogram("voxeld_http_request_seconds", "HTTP request latency by route.", "route", request_seconds_);
  histogram("voxeld_detect_stage_seconds", "Detection time by pipeline stage.", "stage", stage_seconds_);
  histogram("voxeld_model_detect_seconds",
            "Detection requests by served model and the time of the forward pass that answered each.", "model",
            model_seconds_);
  std::snprintf(line, sizeof(line),
                "# HELP voxeld_detect_queue_depth Detection requests waiting.\n# TYPE voxeld_detect_queue_depth gauge\n"
                "voxeld_detect_queue_depth %d\n",
                queue_depth_);
  out += line;
  out += "# HELP voxeld_model_info The served models by name.\n# TYPE voxeld_model_info gauge\n";
  for (const auto& [name, model] : models_) {
    out += "voxeld_model_info{model=\"" + label_value(name) + "\",config=\"" + label_value(model.first) +
           "\",checksum=\"" + model.second + "\"} 1\n";
  }
  return out;
}

}  // namespace voxeld::service
