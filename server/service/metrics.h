// Prometheus text metrics: request counts by route and status, per-stage detection latency histograms, detections
// and their latency by served model, the detection queue's depth, and the served models.
#pragma once

#include <array>
#include <map>
#include <mutex>
#include <string>

#include "net/detector.h"

namespace voxeld::service {

class Metrics {
 public:
  void count_request(const std::string& route, int status, double seconds);
  // One forward pass of `model` that answered `requests` requests (each counted, each with the pass's time).
  void observe_detection(const std::string& model, const StageTimes& times, int requests);
  void set_queue_depth(int depth);
  void set_model(const std::string& name, const std::string& config, const std::string& checksum);
  void remove_model(const std::string& name);
  std::string prometheus_text() const;

 private:
  static constexpr std::array<double, 12> kBuckets = {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05,
                                                      0.1,   0.25,   0.5,   1.0,  2.5,   5.0};
  struct Histogram {
    std::array<long, kBuckets.size()> counts{};
    long count = 0;
    double sum = 0;
    void observe(double seconds);
  };
  mutable std::mutex mutex_;
  std::map<std::pair<std::string, int>, long> requests_;
  std::map<std::string, Histogram> request_seconds_;
  std::map<std::string, Histogram> stage_seconds_;
  std::map<std::string, Histogram> model_seconds_;  // by served name; kept after an unload (counters never go back)
  int queue_depth_ = 0;
  std::map<std::string, std::pair<std::string, std::string>> models_;  // name -> (config, checksum)
};

}  // namespace voxeld::service
