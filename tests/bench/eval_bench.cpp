// KITTI evaluation at the size of KITTI's val split (3769 frames, built by replicating the 60 conformance frames
// and jittering their detections), and IoU-matrix throughput for 1000 x 100 boxes.
#include <benchmark/benchmark.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>

#include "eval/kitti_eval.h"
#include "geometry/iou.h"

namespace {

const std::string kVectors = std::string(VOXELD_SHARED_DIR) + "/kitti_eval_vectors";

const std::vector<voxeld::eval::EvalFrame>& val_sized_frames() {
  static const std::vector<voxeld::eval::EvalFrame> frames = [] {
    std::vector<voxeld::eval::EvalFrame> out;
    if (!std::filesystem::exists(kVectors + "/gt/label_2")) return out;
    const auto loaded = voxeld::eval::load_eval_frames(kVectors + "/gt/label_2", kVectors + "/perturb");
    std::mt19937 rng(3769);
    std::normal_distribution<double> jitter(0.0, 0.15);
    std::uniform_real_distribution<double> score(0.05, 1.0);
    for (int i = 0; i < 3769; ++i) {
      voxeld::eval::EvalFrame f = loaded.frames[static_cast<size_t>(i) % loaded.frames.size()];
      f.id = std::to_string(i);
      for (auto& d : f.det) {
        d.box.x += jitter(rng);
        d.box.z += jitter(rng);
        d.box.ry += jitter(rng) / 3;
        d.bbox.x1 += jitter(rng) * 10;
        d.bbox.x2 += jitter(rng) * 10;
        d.score = score(rng);
      }
      out.push_back(std::move(f));
    }
    return out;
  }();
  return frames;
}

void BM_EvaluateVal3769(benchmark::State& state) {
  const auto& frames = val_sized_frames();
  if (frames.empty()) {
    state.SkipWithError(("no eval vectors at " + kVectors).c_str());
    return;
  }
  size_t dets = 0;
  for (const auto& f : frames) dets += f.det.size();
  double seconds = 0;
  for (auto _ : state) {
    const auto start = std::chrono::steady_clock::now();
    const auto result = voxeld::eval::evaluate(frames, voxeld::eval::OverlapSet::strict());
    benchmark::DoNotOptimize(result.classes.data());
    seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  }
  // Below 1 meets the aim of 5 s for KITTI's val split on 2 cores.
  state.counters["time/aim(5s)"] = seconds / static_cast<double>(state.iterations()) / 5.0;
  state.counters["frames"] = static_cast<double>(frames.size());
  state.counters["detections"] = static_cast<double>(dets);
}
BENCHMARK(BM_EvaluateVal3769)->Unit(benchmark::kSecond)->UseRealTime()->Iterations(3);

// The whole `voxeld eval` command as a user runs it on the val-sized set: 3769 label and result files read,
// both IoU sets, the per-frame IoU and the JSON report, timed from outside the process. Aim: 0.5 s (issue 13).
void BM_EvalCommandVal3769(benchmark::State& state) {
  const auto& frames = val_sized_frames();
  if (frames.empty()) {
    state.SkipWithError(("no eval vectors at " + kVectors).c_str());
    return;
  }
  const std::filesystem::path root = std::filesystem::temp_directory_path() / "voxeld_eval_bench";
  std::filesystem::remove_all(root);
  std::filesystem::create_directories(root / "label_2");
  std::filesystem::create_directories(root / "results");
  for (const auto& f : frames) {
    voxeld::write_labels((root / "label_2" / (f.id + ".txt")).string(), f.gt);
    voxeld::write_results((root / "results" / (f.id + ".txt")).string(), f.det);
  }
  const std::string command = std::string(VOXELD_BINARY) + " eval --gt " + (root / "label_2").string() + " --det " +
                              (root / "results").string() + " --json " + (root / "report.json").string() + " > " +
                              (root / "stdout.txt").string();
  double seconds = 0;
  for (auto _ : state) {
    const auto start = std::chrono::steady_clock::now();
    if (std::system(command.c_str()) != 0) {
      state.SkipWithError(("failed: " + command).c_str());
      break;
    }
    seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  }
  // The command's own account ("evaluated N frames in S s", from its first line of work), and the start of a
  // process that does nothing: the front (`voxeld eval --help`, no LibTorch, PCL or OpenCV) and voxeld-core
  // (`voxeld --help`, handed on by exec): the dynamic loader and the libraries' static initialisers.
  double own = 0;
  {
    std::ifstream out(root / "stdout.txt");
    for (std::string line; std::getline(out, line);)
      if (line.rfind("evaluated ", 0) == 0) own = std::atof(line.substr(line.find(" in ") + 4).c_str());
  }
  auto start_seconds = [&](const std::string& args) {
    const auto start = std::chrono::steady_clock::now();
    if (std::system((std::string(VOXELD_BINARY) + " " + args + " > /dev/null").c_str()) != 0)
      state.SkipWithError(args.c_str());
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  };
  state.counters["front_start_s"] = start_seconds("eval --help");
  state.counters["core_start_s"] = start_seconds("--help");
  state.counters["own_s"] = own;
  state.counters["seconds"] = seconds / static_cast<double>(state.iterations());
  state.counters["time/aim(0.5s)"] = seconds / static_cast<double>(state.iterations()) / 0.5;
  state.counters["frames"] = static_cast<double>(frames.size());
  if (!std::getenv("VOXELD_BENCH_KEEP")) std::filesystem::remove_all(root);  // kept: a tree to profile on
}
BENCHMARK(BM_EvalCommandVal3769)->Unit(benchmark::kSecond)->UseRealTime()->Iterations(5);

std::vector<voxeld::Box3D> random_boxes(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> x(0, 70), y(-40, 40), heading(-3.14, 3.14), l(3.2, 4.6), w(1.4, 1.9);
  std::vector<voxeld::Box3D> boxes;
  for (int i = 0; i < n; ++i) boxes.push_back({x(rng), y(rng), -1.0, l(rng), w(rng), 1.56, heading(rng)});
  return boxes;
}

void BM_BevIouMatrix1000x100(benchmark::State& state) {
  const auto a = random_boxes(1000, 1), b = random_boxes(100, 2);
  for (auto _ : state) benchmark::DoNotOptimize(voxeld::bev_iou_matrix(a, b).data());
  state.counters["pairs/s"] =
      benchmark::Counter(1e5 * static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_BevIouMatrix1000x100)->Unit(benchmark::kMillisecond)->UseRealTime();

// All pairs overlapping: every pair goes through the polygon clipping, the worst case.
void BM_BevIouMatrixOverlapping1000x100(benchmark::State& state) {
  auto a = random_boxes(1000, 3), b = random_boxes(100, 4);
  for (auto& box : a) box.x = box.y = 0;
  for (auto& box : b) box.x = box.y = 0.5;
  for (auto _ : state) benchmark::DoNotOptimize(voxeld::iou_3d_matrix(a, b).data());
  state.counters["pairs/s"] =
      benchmark::Counter(1e5 * static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_BevIouMatrixOverlapping1000x100)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
