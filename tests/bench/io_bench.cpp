// KITTI I/O benchmarks on a real frame: .bin read + parse against a plain memory copy of the same bytes, and
// the camera field-of-view crop. Prints ms a frame and M points/s; the ratio read/memcpy is the read overhead.
#include <benchmark/benchmark.h>

#include <cstring>
#include <filesystem>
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
  state.counters["Mpoints/s"] = benchmark::Counter(
      static_cast<double>(points) * static_cast<double>(state.iterations()) / 1e6, benchmark::Counter::kIsRate);
  state.counters["points"] = static_cast<double>(points);
}

void BM_MemcpyFrame(benchmark::State& state) {
  if (!have_frame(state)) return;
  const voxeld::PointCloud cloud = voxeld::read_kitti_bin(kFrame);
  std::vector<float> dst(static_cast<size_t>(cloud.size()));
  for (auto _ : state) {
    std::memcpy(dst.data(), cloud.data(), dst.size() * sizeof(float));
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

BENCHMARK_MAIN();
