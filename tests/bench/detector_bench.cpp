// The detector on a full real frame (cropped to the camera as it trains): per-stage inference time for the
// CPU default and the paper's config, one training step, and the machine's dense-conv peak against the
// network's work, so the efficiency is visible.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

#include "detector/sample.h"
#include "kitti/dataset.h"
#include "net/detector.h"
#include "net/surround.h"
#include "net/trainer.h"

namespace {

// Peak resident memory of this process since the last reset_peak_rss(), in MiB (Linux: VmHWM, reset through
// /proc/self/clear_refs), so each benchmark reports its own peak.
void reset_peak_rss() {
  std::ofstream("/proc/self/clear_refs") << "5";
}
double peak_rss_mib() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  }
  return 0;
}

const std::string kKitti = std::string(VOXELD_SHARED_DIR) + "/kitti";

voxeld::PointCloud frame_points(const voxeld::DetectorConfig& config) {
  const auto index = voxeld::KittiIndex::open(kKitti);
  const auto frame = index.load("000008");
  return voxeld::crop_points(frame.points, frame.calib, frame.image_size, config);
}

// The machine's dense-convolution speed: a 3x3, 64 -> 64 Conv2d on 2 x 128 x 128, LibTorch on 2 threads; compare
// each network's GFLOP/s with it.
void BM_ConvPeak(benchmark::State& state) {
  voxeld::set_compute_threads(2);
  for (auto _ : state) state.counters["GFLOP/s"] = voxeld::measure_conv_gflops();
}
BENCHMARK(BM_ConvPeak)->Unit(benchmark::kMillisecond)->Iterations(1);

void BM_TrainStep(benchmark::State& state, const std::string& config_name) {
  if (!std::filesystem::exists(kKitti)) {
    state.SkipWithError("no ../shared/kitti");
    return;
  }
  voxeld::set_compute_threads(2);
  reset_peak_rss();
  const auto config = voxeld::load_config(config_name);
  voxeld::Detector detector(config);
  const auto index = voxeld::KittiIndex::open(kKitti);
  std::vector<voxeld::PointCloud> points;
  std::vector<std::vector<voxeld::GroundTruth>> gt;
  for (const char* id : {"000008", "000045"}) {
    const auto frame = index.load(id);
    points.push_back(voxeld::crop_points(frame.points, frame.calib, frame.image_size, config));
    gt.push_back(voxeld::ground_truth_of(frame.labels, *frame.calib, config));
  }
  detector.benchmark_train_step(points, gt);  // warm-up
  for (auto _ : state) benchmark::DoNotOptimize(detector.benchmark_train_step(points, gt));
  state.counters["samples/s"] =
      benchmark::Counter(2.0 * static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
  state.counters["peak_rss_MiB"] = peak_rss_mib();
}
BENCHMARK_CAPTURE(BM_TrainStep, cpu_default, std::string("cpu_default"))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);
// Both stages: the RoI head on 128 RoIs a frame sampled from the proposals.
BENCHMARK_CAPTURE(BM_TrainStep, cpu_default_roi, std::string("cpu_default_roi"))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);

void BM_Detect(benchmark::State& state, const std::string& config_name, std::vector<std::string> overrides = {}) {
  if (!std::filesystem::exists(kKitti)) {
    state.SkipWithError("no ../shared/kitti");
    return;
  }
  voxeld::set_compute_threads(2);
  reset_peak_rss();
  const auto config = voxeld::with_overrides(voxeld::load_config(config_name), overrides, "bench");
  voxeld::Detector detector(config);
  const auto points = frame_points(config);
  detector.detect(points);  // warm-up: oneDNN builds its kernels on the first call
  voxeld::StageTimes sum;
  for (auto _ : state) {
    voxeld::StageTimes t;
    benchmark::DoNotOptimize(detector.detect(points, &t));
    sum.voxelize += t.voxelize, sum.vfe += t.vfe, sum.backbone_3d += t.backbone_3d;
    sum.backbone_2d += t.backbone_2d, sum.dense_head += t.dense_head, sum.roi_head += t.roi_head;
    sum.postprocess += t.postprocess;
  }
  const double n = static_cast<double>(state.iterations());
  state.counters["voxelize_ms"] = sum.voxelize / n;
  state.counters["vfe_ms"] = sum.vfe / n;
  state.counters["backbone_3d_ms"] = sum.backbone_3d / n;
  state.counters["backbone_2d_ms"] = sum.backbone_2d / n;
  state.counters["head_ms"] = sum.dense_head / n;
  state.counters["roi_head_ms"] = sum.roi_head / n;
  state.counters["post_ms"] = sum.postprocess / n;
  state.counters["frame_ms"] = sum.total() / n;
  state.counters["points"] = static_cast<double>(points.rows());
  state.counters["params"] = static_cast<double>(detector.parameter_count());
  const double gflop = voxeld::network_gflops(config, detector.last_voxel_count());
  state.counters["GFLOP"] = gflop;
  const double seconds = (sum.vfe + sum.backbone_3d + sum.backbone_2d + sum.dense_head + sum.roi_head) / n / 1000;
  state.counters["GFLOP/s"] = gflop / seconds;
  state.counters["peak_rss_MiB"] = peak_rss_mib();
}
BENCHMARK_CAPTURE(BM_Detect, cpu_default, std::string("cpu_default"))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);
// The same network with the sparse middle layers (untrained weights: the time does not depend on them).
BENCHMARK_CAPTURE(BM_Detect, cpu_default_sparse, std::string("cpu_default"), std::vector<std::string>{"middle=sparse"})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);
// Two stages: the sparse CPU default with its RoI head, and the same with the dense middle layers (RoI pooling from
// the Conv3D volumes at the sites holding points). Untrained, the proposal NMS still keeps its 100 RoIs.
BENCHMARK_CAPTURE(BM_Detect, cpu_default_roi, std::string("cpu_default_roi"))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);
BENCHMARK_CAPTURE(BM_Detect, cpu_default_roi_dense, std::string("cpu_default_roi"),
                  std::vector<std::string>{"middle=conv3d"})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);
BENCHMARK_CAPTURE(BM_Detect, kitti_voxelnet, std::string("kitti_voxelnet"))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(2);

BENCHMARK_CAPTURE(BM_Detect, kitti_voxelnet_sparse, std::string("kitti_voxelnet"),
                  std::vector<std::string>{"middle=sparse"})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(3);

// The seed's model (VoxelNet + RoI head) at the paper's settings, dense and sparse, and Voxel R-CNN's reference
// configuration (0.05 m voxels, sparse 4-level backbone).
BENCHMARK_CAPTURE(BM_Detect, kitti_voxelnet_roi, std::string("kitti_voxelnet_roi"))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(2);
BENCHMARK_CAPTURE(BM_Detect, kitti_voxelnet_roi_sparse, std::string("kitti_voxelnet_roi"),
                  std::vector<std::string>{"middle=sparse"})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(3);
BENCHMARK_CAPTURE(BM_Detect, kitti_voxel_rcnn, std::string("kitti_voxel_rcnn"))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(3);

// The real mix (issue 13): the served model on the 18 real frames of ../shared/kitti/ImageSets/val.txt and
// ../shared/kitti_extra/ImageSets/all.txt, cropped to the camera. One warm-up pass, then `passes` passes; each
// stage's mean and p99 over the frames of those passes, the network's GFLOP a frame and its GFLOP/s against the
// conv peak. threads: compute threads; reference: the autograd modules instead of the inference plan.
void BM_RealMix(benchmark::State& state, const std::string& model, int threads, bool reference,
                bool test_time_flip = false) {
  std::vector<voxeld::PointCloud> clouds;
  const std::pair<std::string, std::string> sets[] = {{kKitti, "val"},
                                                      {std::string(VOXELD_SHARED_DIR) + "/kitti_extra", "all"}};
  // An empty name: the checkpoint $VOXELD_BENCH_MODEL names (a candidate timed in the same run as the zoo's).
  const char* candidate = std::getenv("VOXELD_BENCH_MODEL");
  if (model.empty() && candidate == nullptr) {
    state.SkipWithError("set VOXELD_BENCH_MODEL to a checkpoint to time it on the real mix");
    return;
  }
  auto detector = voxeld::Detector::load(
      model.empty() ? std::string(candidate) : std::string(VOXELD_SOURCE_DIR) + "/model/zoo/" + model + ".ckpt");
  for (const auto& [root, set] : sets) {
    if (!std::filesystem::exists(root + "/ImageSets/" + set + ".txt")) {
      state.SkipWithError(("no " + root + ": the real mix needs ../shared/kitti and ../shared/kitti_extra").c_str());
      return;
    }
    const auto index = voxeld::KittiIndex::open(root);
    for (const std::string& id : index.image_set(set)) {
      const auto frame = index.load(id);
      clouds.push_back(voxeld::crop_points(frame.points, frame.calib, frame.image_size, detector->config()));
    }
  }
  voxeld::set_compute_threads(threads);
  voxeld::DetectOptions options;
  options.reference = reference;
  options.test_time_flip = test_time_flip;
  constexpr int kPasses = 5;
  std::vector<voxeld::StageTimes> times;
  std::vector<double> wall_ms;  // each detect() call on the clock, beside the sum of its stages
  double gflop = 0;
  for (auto _ : state) {
    for (const auto& cloud : clouds) detector->detect(cloud, nullptr, options);  // warm-up
    for (int pass = 0; pass < kPasses; ++pass) {
      for (const auto& cloud : clouds) {
        voxeld::StageTimes t;
        const auto start = std::chrono::steady_clock::now();
        benchmark::DoNotOptimize(detector->detect(cloud, &t, options));
        wall_ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
        times.push_back(t);
        if (pass == 0)
          gflop += voxeld::network_gflops(detector->config(), detector->last_voxel_count()) * detector->ensemble_size();
      }
    }
  }
  gflop /= static_cast<double>(clouds.size());
  auto summary = [&](const std::string& name, std::vector<double> v) {
    std::sort(v.begin(), v.end());
    double sum = 0;
    for (double x : v) sum += x;
    state.counters[name + "_ms"] = sum / static_cast<double>(v.size());
    state.counters[name + "_p99_ms"] = v[std::min(v.size() - 1, static_cast<size_t>(0.99 * v.size()))];
  };
  auto stat = [&](const char* name, double voxeld::StageTimes::*field) {
    std::vector<double> v;
    for (const auto& t : times) v.push_back(field ? t.*field : t.total());
    summary(name, std::move(v));
  };
  stat("frame", nullptr);
  summary("wall", wall_ms);
  stat("voxelize", &voxeld::StageTimes::voxelize);
  stat("vfe", &voxeld::StageTimes::vfe);
  stat("backbone_3d", &voxeld::StageTimes::backbone_3d);
  stat("backbone_2d", &voxeld::StageTimes::backbone_2d);
  stat("head", &voxeld::StageTimes::dense_head);
  stat("roi_head", &voxeld::StageTimes::roi_head);
  stat("post", &voxeld::StageTimes::postprocess);
  double network_ms = 0;
  for (const auto& t : times) network_ms += t.vfe + t.backbone_3d + t.backbone_2d + t.dense_head + t.roi_head;
  network_ms /= static_cast<double>(times.size());
  state.counters["frames"] = static_cast<double>(clouds.size());
  state.counters["GFLOP"] = gflop;
  state.counters["GFLOP/s"] = gflop / (network_ms / 1000);
  const double peak = voxeld::measure_conv_gflops();
  state.counters["peak_share_%"] = 100 * gflop / (network_ms / 1000) / peak;
}
BENCHMARK_CAPTURE(BM_RealMix, cpu_real_roi_2threads, std::string("cpu_real_roi"), 2, false)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(1);
BENCHMARK_CAPTURE(BM_RealMix, cpu_real_roi_1thread, std::string("cpu_real_roi"), 1, false)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(1);
// The three-class model (issue 28): Car, Pedestrian and Cyclist, its head on the 0.4 m grid.
BENCHMARK_CAPTURE(BM_RealMix, cpu_three_class_roi_2threads, std::string("cpu_three_class_roi"), 2, false)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(1);
// With the test-time flip: each frame and its mirror image in one batch, the boxes fused (issue 26's row).
BENCHMARK_CAPTURE(BM_RealMix, cpu_real_roi_2threads_test_time_flip, std::string("cpu_real_roi"), 2, false, true)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(1);
// The served default: two models as one (voxeld export --model A --model B), against issue 26's 60 ms budget.
BENCHMARK_CAPTURE(BM_RealMix, cpu_real_roi_pair_2threads, std::string("cpu_real_roi_pair"), 2, false)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(1);
// The same model through the autograd modules (the path training runs), for the ratio.
BENCHMARK_CAPTURE(BM_RealMix, cpu_real_roi_2threads_reference, std::string("cpu_real_roi"), 2, true)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(1);
// A candidate checkpoint ($VOXELD_BENCH_MODEL), timed in the same run as the zoo's models; skipped without it.
BENCHMARK_CAPTURE(BM_RealMix, candidate_2threads, std::string(), 2, false)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->Iterations(1);

// Surround detection (issue 30): the served model on the full 360-degree scans of the 18 real-val frames (no crop
// to a camera). fov=front runs the model on its own range ahead; fov=full runs the four quarter-turn sectors
// (net/surround.h), as one batch of 4 or one by one. One warm-up pass, then 3 timed passes; the frame's mean and
// the ratio full / front.
void BM_Surround(benchmark::State& state, int threads) {
  std::vector<voxeld::PointCloud> scans;
  const std::pair<std::string, std::string> sets[] = {{kKitti, "val"},
                                                      {std::string(VOXELD_SHARED_DIR) + "/kitti_extra", "all"}};
  for (const auto& [root, set] : sets) {
    if (!std::filesystem::exists(root + "/ImageSets/" + set + ".txt")) {
      state.SkipWithError(
          ("no " + root + ": the surround bench needs ../shared/kitti and ../shared/kitti_extra").c_str());
      return;
    }
    const auto index = voxeld::KittiIndex::open(root);
    for (const std::string& id : index.image_set(set)) scans.push_back(index.load(id).points);
  }
  auto detector = voxeld::Detector::load(std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_real_roi.ckpt");
  voxeld::set_compute_threads(threads);
  voxeld::SurroundOptions batched, one_by_one;
  one_by_one.batched = false;
  voxeld::SurroundDetector full_batched(*detector, batched), full_single(*detector, one_by_one);
  constexpr int kPasses = 3;
  double front_ms = 0, batched_ms = 0, single_ms = 0;
  size_t front_boxes = 0, full_boxes = 0;
  for (auto _ : state) {
    for (const auto& scan : scans) detector->detect(scan), full_batched.detect(scan), full_single.detect(scan);
    for (int pass = 0; pass < kPasses; ++pass) {
      for (const auto& scan : scans) {
        voxeld::StageTimes t;
        front_boxes += detector->detect(scan, &t).size();
        front_ms += t.total();
        full_boxes += full_batched.detect(scan, &t).size();
        batched_ms += t.total();
        full_single.detect(scan, &t);
        single_ms += t.total();
      }
    }
  }
  const double frames = static_cast<double>(scans.size() * kPasses);
  state.counters["front_ms"] = front_ms / frames;
  state.counters["full_batched_ms"] = batched_ms / frames;
  state.counters["full_one_by_one_ms"] = single_ms / frames;
  state.counters["full_over_front"] = std::min(batched_ms, single_ms) / front_ms;
  state.counters["front_boxes"] = static_cast<double>(front_boxes) / frames;
  state.counters["full_boxes"] = static_cast<double>(full_boxes) / frames;
  std::printf("surround: front %.1f ms, full %.1f ms batched / %.1f ms one by one, x%.2f (%d threads)\n",
              front_ms / frames, batched_ms / frames, single_ms / frames, std::min(batched_ms, single_ms) / front_ms,
              threads);
}
BENCHMARK_CAPTURE(BM_Surround, cpu_real_roi_2threads, 2)->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(1);

}  // namespace

BENCHMARK_MAIN();
