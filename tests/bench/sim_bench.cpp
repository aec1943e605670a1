// SynthKITTI throughput: frames/s of scene generation + HDL-64E scan (+ labels), with and without the camera
// image, on one thread and on all; the aim is 10 frames/s on 2 cores so a 3000-frame dataset takes minutes.
#include <benchmark/benchmark.h>
#include <omp.h>

#include <atomic>

#include "sim/synth_kitti.h"

namespace {

void BM_GenerateFrame(benchmark::State& state) {
  const bool image = state.range(0) != 0;
  const int threads = static_cast<int>(state.range(1));
  std::atomic<int> next{0};
  size_t points = 0;
  for (auto _ : state) {
    // `threads` frames at once, as write_dataset runs them.
#pragma omp parallel for num_threads(threads) reduction(+ : points)
    for (int t = 0; t < threads; ++t) {
      const auto frame = voxeld::sim::generate_frame(1, next++, image);
      points += static_cast<size_t>(frame.points.rows());
    }
  }
  const double frames = static_cast<double>(state.iterations()) * threads;
  state.counters["frames/s"] = benchmark::Counter(frames, benchmark::Counter::kIsRate);
  state.counters["points/frame"] = static_cast<double>(points) / frames;
  // Frames/s over the aim of 10: 1 or more meets it.
  state.counters["vs_aim"] = benchmark::Counter(frames / 10.0, benchmark::Counter::kIsRate);
}
BENCHMARK(BM_GenerateFrame)
    ->ArgNames({"image", "threads"})
    ->Args({0, 1})
    ->Args({1, 1})
    ->Args({1, 2})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(2.0);

}  // namespace

BENCHMARK_MAIN();
