// KITTI I/O benchmarks on a real frame: .bin read + parse against a plain memory copy of the same bytes, and
// the camera field-of-view crop. Prints ms a frame and M points/s; the ratio read/memcpy is the read overhead.
#include <benchmark/benchmark.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <map>
#include <vector>

#include "kitti/camera_geometry.h"
#include "kitti/dataset.h"

namespace {

const std::string kShared = VOXELD_SHARED_DIR;
const std::string kFrame = kShared + "/kitti/training/velodyne/000000.bin";

bool have_frame(benchmark::State& state) {
  if (std::filesystem::exists(kFrame)) return true;
  state.SkipWithError(("no real frame at " + kFrame).c_str());
  return false;
}

void report(benchmark::State& state, int64_t points) {
  state.counters["points/s"] = benchmark::Counter(static_cast<double>(points) * static_cast<double>(state.iterations()),
                                                  benchmark::Counter::kIsRate);
  state.counters["points"] = static_cast<double>(points);
}

void BM_MemcpyFrame(benchmark::State& state) {
  if (!have_frame(state)) return;
  const voxeld::PointCloud cloud = voxeld::read_kitti_bin(kFrame);
  for (auto _ : state) {
    // Into a fresh buffer each time, as any reader that returns a new cloud must.
    voxeld::PointCloud dst(cloud.rows(), 4);
    std::memcpy(dst.data(), cloud.data(), static_cast<size_t>(cloud.size()) * sizeof(float));
    benchmark::DoNotOptimize(dst.data());
    benchmark::ClobberMemory();
  }
  report(state, cloud.rows());
}
BENCHMARK(BM_MemcpyFrame)->Unit(benchmark::kMillisecond);

void BM_ReadKittiBin(benchmark::State& state) {
  if (!have_frame(state)) return;
  int64_t points = 0;
  for (auto _ : state) {
    const voxeld::PointCloud cloud = voxeld::read_kitti_bin(kFrame);  // page cache warm after the first run
    points = cloud.rows();
    benchmark::DoNotOptimize(cloud.data());
  }
  report(state, points);
}
BENCHMARK(BM_ReadKittiBin)->Unit(benchmark::kMillisecond);

void BM_ParseKittiBinFromMemory(benchmark::State& state) {
  if (!have_frame(state)) return;
  const voxeld::PointCloud source = voxeld::read_kitti_bin(kFrame);
  for (auto _ : state) {
    const voxeld::PointCloud cloud =
        voxeld::parse_kitti_bin(source.data(), static_cast<size_t>(source.size()) * sizeof(float), "upload");
    benchmark::DoNotOptimize(cloud.data());
  }
  report(state, source.rows());
}
BENCHMARK(BM_ParseKittiBinFromMemory)->Unit(benchmark::kMillisecond);

void BM_FieldOfViewCrop(benchmark::State& state) {
  if (!have_frame(state)) return;
  const voxeld::KittiIndex index = voxeld::KittiIndex::open(kShared + "/kitti");
  const voxeld::KittiFrame frame = index.load("000000");
  for (auto _ : state) {
    const voxeld::PointCloud cropped = voxeld::crop_to_field_of_view(frame.points, *frame.calib, *frame.image_size);
    benchmark::DoNotOptimize(cropped.data());
  }
  report(state, frame.points.rows());
}
BENCHMARK(BM_FieldOfViewCrop)->Unit(benchmark::kMillisecond);

}  // namespace

namespace {

// Prints the usual table, then each benchmark's time as a ratio to the memory-copy baseline.
class RatioReporter : public benchmark::ConsoleReporter {
 public:
  void ReportRuns(const std::vector<Run>& runs) override {
    ConsoleReporter::ReportRuns(runs);
    for (const Run& run : runs) times_ms_[run.benchmark_name()] = run.GetAdjustedRealTime();
  }
  void Finalize() override {
    ConsoleReporter::Finalize();
    const auto baseline = times_ms_.find("BM_MemcpyFrame");
    if (baseline == times_ms_.end() || baseline->second <= 0) return;
    std::printf("\nratio to a memory copy of the same frame (%.3f ms):\n", baseline->second);
    for (const auto& [name, ms] : times_ms_)
      std::printf("  %-28s %6.3f ms  %5.2fx\n", name.c_str(), ms, ms / baseline->second);
    std::printf("aim: read near memory-copy speed; field-of-view crop under 1 ms a frame on one core\n");
  }

 private:
  std::map<std::string, double> times_ms_;
};

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  RatioReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();
  return 0;
}
