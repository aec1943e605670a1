// Prometheus text metrics: request counts by route and status, per-stage detection latency histograms, the
// detection queue's depth, and the served model.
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
  void observe_detection(const StageTimes& times);
  void set_queue_depth(int depth);
  void set_model(const std::string& name, const std::string& checksum);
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
  int queue_depth_ = 0;
  std::string model_name_, model_checksum_;
};

}  // namespace voxeld::service
