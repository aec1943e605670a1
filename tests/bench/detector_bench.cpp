// The detector on a full real frame (cropped to the camera as it trains): per-stage inference time for the
// CPU default and the paper's config, one training step, and the machine's dense-conv peak against the
// network's work, so the efficiency is visible.
#include <benchmark/benchmark.h>

#include <chrono>
#include <filesystem>

#include "detector/sample.h"
#include "kitti/dataset.h"
#include "net/detector.h"
#include "net/trainer.h"

namespace {

const std::string kKitti = std::string(VOXELD_SHARED_DIR) + "/kitti";

voxeld::PointCloud frame_points(const voxeld::DetectorConfig& config) {
  const auto index = voxeld::KittiIndex::open(kKitti);
  const auto frame = index.load("000008");
  return voxeld::crop_points(frame.points, frame.calib, frame.image_size, config);
}

void BM_Detect(benchmark::State& state, const std::string& config_name) {
  if (!std::filesystem::exists(kKitti)) {
    state.SkipWithError("no ../shared/kitti");
    return;
  }
  voxeld::set_compute_threads(2);
  const auto config = voxeld::load_config(config_name);
  voxeld::Detector detector(config);
  const auto points = frame_points(config);
  detector.detect(points);  // warm-up: oneDNN builds its kernels on the first call
  voxeld::StageTimes sum;
  for (auto _ : state) {
    voxeld::StageTimes t;
    benchmark::DoNotOptimize(detector.detect(points, &t));
    sum.voxelize += t.voxelize, sum.vfe += t.vfe, sum.backbone_3d += t.backbone_3d;
    sum.backbone_2d += t.backbone_2d, sum.dense_head += t.dense_head, sum.postprocess += t.postprocess;
  }
  const double n = static_cast<double>(state.iterations());
  state.counters["voxelize_ms"] = sum.voxelize / n;
  state.counters["vfe_ms"] = sum.vfe / n;
  state.counters["backbone_3d_ms"] = sum.backbone_3d / n;
  state.counters["backbone_2d_ms"] = sum.backbone_2d / n;
  state.counters["head_ms"] = sum.dense_head / n;
  state.counters["post_ms"] = sum.postprocess / n;
  state.counters["points"] = static_cast<double>(points.rows());
  state.counters["params"] = static_cast<double>(detector.parameter_count());
}
BENCHMARK_CAPTURE(BM_Detect, cpu_default, std::string("cpu_default"))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);
BENCHMARK_CAPTURE(BM_Detect, kitti_voxelnet, std::string("kitti_voxelnet"))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(2);

}  // namespace

BENCHMARK_MAIN();
