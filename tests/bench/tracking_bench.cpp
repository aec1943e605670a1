// Tracking: the tracker's own cost a scan (no detection) for 10, 100 and 300 objects (aim: under 1 ms for 100),
// and the tracking evaluation of every set of ../shared/kitti_tracking_vectors by both tools' rules, in process
// and as the `voxeld eval-tracking` command a user runs.
#include <benchmark/benchmark.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>

#include "eval/tracking_eval.h"
#include "track/tracker.h"

namespace {

const std::string kVectors = std::string(VOXELD_SHARED_DIR) + "/kitti_tracking_vectors";
const char* kSets[] = {"exact", "dropped", "jitter", "idswitch", "false", "relabel", "empty", "pointrcnn_iou"};

// `objects` cars on a 10 x n grid 6 m apart, each driving at its own speed, seen with 0.1 m of noise; a tenth of
// them missed in each scan.
void BM_TrackerScan(benchmark::State& state) {
  const int objects = static_cast<int>(state.range(0));
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0, 0.1);
  std::uniform_real_distribution<double> speed(-15, 15), coin(0, 1);
  std::vector<double> vx(static_cast<size_t>(objects));
  for (double& v : vx) v = speed(rng);
  // 200 scans prepared up front: what is timed is the tracker alone.
  std::vector<std::vector<voxeld::Detection>> scans(200);
  for (size_t k = 0; k < scans.size(); ++k) {
    for (int i = 0; i < objects; ++i) {
      if (coin(rng) < 0.1) continue;
      const double x = 6.0 * (i % 10) + vx[static_cast<size_t>(i)] * 0.1 * static_cast<double>(k) + noise(rng);
      const double y = 6.0 * (i / 10) + noise(rng);
      scans[k].push_back({{x, y, -1.0, 4.2, 1.8, 1.6, noise(rng) * 0.1}, 0, "Car", 0.9f});
    }
  }
  double seconds = 0;
  long updates = 0;
  for (auto _ : state) {
    voxeld::Tracker tracker;
    const auto start = std::chrono::steady_clock::now();
    for (size_t k = 0; k < scans.size(); ++k) benchmark::DoNotOptimize(tracker.update(scans[k], 0.1 * k).data());
    seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    updates += static_cast<long>(scans.size());
  }
  const double ms = 1e3 * seconds / static_cast<double>(updates);
  state.counters["ms/scan"] = ms;
  state.counters["time/aim(1ms)"] = ms / 1.0;  // the aim is for 100 objects
  state.counters["objects"] = objects;
}
BENCHMARK(BM_TrackerScan)->Arg(10)->Arg(100)->Arg(300)->Unit(benchmark::kMillisecond)->UseRealTime();

std::vector<std::vector<voxeld::eval::TrackingSequence>> vector_sets() {
  std::vector<std::vector<voxeld::eval::TrackingSequence>> out;
  if (!std::filesystem::exists(kVectors + "/expected.json")) return out;
  const auto seqmap = voxeld::read_seqmap(kVectors + "/gt/evaluate_tracking.seqmap");
  for (const char* set : kSets)
    out.push_back(voxeld::eval::read_tracking_sequences(kVectors + "/gt/label_02",
                                                        kVectors + "/results/" + set + "/data", seqmap));
  return out;
}

// Both tools' figures, both classes, every set (what the conformance test checks), in process.
void BM_EvalTrackingVectors(benchmark::State& state) {
  const auto sets = vector_sets();
  if (sets.empty()) {
    state.SkipWithError(("no tracking vectors at " + kVectors).c_str());
    return;
  }
  for (auto _ : state) {
    for (const auto& s : sets)
      for (auto c : {voxeld::eval::TrackingClass::Car, voxeld::eval::TrackingClass::Pedestrian}) {
        benchmark::DoNotOptimize(voxeld::eval::evaluate_tracking_devkit(s, c).mota);
        benchmark::DoNotOptimize(voxeld::eval::evaluate_tracking_trackeval(s, c).hota[0]);
      }
  }
  state.counters["sets"] = static_cast<double>(sets.size());
}
BENCHMARK(BM_EvalTrackingVectors)->Unit(benchmark::kMillisecond)->UseRealTime();

// One set (jitter) read from its files, and scored by the devkit's rules alone (both classes): the parts of a
// command's time.
void BM_ReadOneSet(benchmark::State& state) {
  if (!std::filesystem::exists(kVectors + "/expected.json")) {
    state.SkipWithError(("no tracking vectors at " + kVectors).c_str());
    return;
  }
  const auto seqmap = voxeld::read_seqmap(kVectors + "/gt/evaluate_tracking.seqmap");
  for (auto _ : state)
    benchmark::DoNotOptimize(
        voxeld::eval::read_tracking_sequences(kVectors + "/gt/label_02", kVectors + "/results/jitter/data", seqmap)
            .size());
}
BENCHMARK(BM_ReadOneSet)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_DevkitOneSet(benchmark::State& state) {
  const auto sets = vector_sets();
  if (sets.empty()) {
    state.SkipWithError(("no tracking vectors at " + kVectors).c_str());
    return;
  }
  for (auto _ : state)
    for (auto c : {voxeld::eval::TrackingClass::Car, voxeld::eval::TrackingClass::Pedestrian})
      benchmark::DoNotOptimize(voxeld::eval::evaluate_tracking_devkit(sets[2], c).mota);
}
BENCHMARK(BM_DevkitOneSet)->Unit(benchmark::kMillisecond)->UseRealTime();

// `voxeld eval-tracking --protocol devkit` on every set, as a user runs it (process start, reading, per-sequence
// figures): the per-set seconds to set beside the devkit script's (docs/tracking.md).
void BM_EvalTrackingCommandPerSet(benchmark::State& state) {
  if (!std::filesystem::exists(kVectors + "/expected.json")) {
    state.SkipWithError(("no tracking vectors at " + kVectors).c_str());
    return;
  }
  double seconds = 0;
  for (auto _ : state) {
    for (const char* set : kSets) {
      const std::string command = std::string(VOXELD_BINARY) + " eval-tracking --gt " + kVectors +
                                  "/gt/label_02 --det " + kVectors + "/results/" + set + "/data > /dev/null";
      const auto start = std::chrono::steady_clock::now();
      if (std::system(command.c_str()) != 0) state.SkipWithError(("failed: " + command).c_str());
      seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    }
  }
  state.counters["s/set"] = seconds / static_cast<double>(state.iterations()) / 8.0;
}
BENCHMARK(BM_EvalTrackingCommandPerSet)->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(5);

}  // namespace

BENCHMARK_MAIN();
