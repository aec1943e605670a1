// Detection through the real server under load: latency p50 / p99 and throughput with 1, 4 and 16 concurrent
// clients posting a full real frame (000008, octet-stream body, with its calibration), beside the same model run
// offline in one process on the same frame. Prints the ratio of served to offline throughput (aim >= 0.9) and the
// error count (aim 0).
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>
#include <vector>

#include "detector/sample.h"
#include "kitti/dataset.h"
#include "net/detector.h"
#include "support/server_process.h"
#include "support/test_support.h"

namespace {

using Clock = std::chrono::steady_clock;
const std::string kKitti = std::string(VOXELD_SHARED_DIR) + "/kitti";
// The served default (two stages); VOXELD_BENCH_MODEL names another checkpoint (e.g. model/zoo/cpu_default.ckpt).
const std::string kModel = std::getenv("VOXELD_BENCH_MODEL") != nullptr
                               ? std::string(std::getenv("VOXELD_BENCH_MODEL"))
                               : std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_real_roi.ckpt";

}  // namespace

int main() {
  if (!std::filesystem::exists(kKitti)) {
    std::printf("load bench: SKIP, no %s\n", kKitti.c_str());
    return 0;
  }
  const std::string cloud_path = kKitti + "/training/velodyne/000008.bin";
  const std::string calib_path = kKitti + "/training/calib/000008.txt";
  const std::string body = voxeld::testing::read_text(cloud_path);

  // Offline: the model in this process, 2 compute threads, the same crop the server applies.
  voxeld::set_compute_threads(2);
  auto detector = voxeld::Detector::load(kModel);
  const auto index = voxeld::KittiIndex::open(kKitti);
  const auto frame = index.load("000008");
  const auto points = voxeld::crop_points(frame.points, frame.calib, std::nullopt, detector->config());
  for (int i = 0; i < 3; ++i) detector->detect(points);  // warm-up
  const int offline_n = 40;
  std::vector<double> offline;
  const auto t0 = Clock::now();
  for (int i = 0; i < offline_n; ++i) {
    const auto s = Clock::now();
    detector->detect(points);
    offline.push_back(std::chrono::duration<double, std::milli>(Clock::now() - s).count());
  }
  const double offline_rps = offline_n / std::chrono::duration<double>(Clock::now() - t0).count();
  detector.reset();
  std::printf("offline, one process: p50 %.1f ms, p99 %.1f ms, %.2f frames/s\n",
              voxeld::testing::percentile(offline, 0.5), voxeld::testing::percentile(offline, 0.99), offline_rps);

  // VOXELD_BENCH_SERVE_THREADS: the server's --threads (default 2, as offline).
  const std::string serve_threads =
      std::getenv("VOXELD_BENCH_SERVE_THREADS") != nullptr ? std::getenv("VOXELD_BENCH_SERVE_THREADS") : "2";
  for (int max_batch : {1, 4}) {
    voxeld::testing::TempDir state;
    voxeld::testing::ServerProcess server({"--model", kModel, "--data-root", kKitti, "--state-dir", state.file("s"),
                                           "--threads", serve_threads, "--http-threads", "16", "--queue", "32",
                                           "--max-batch", std::to_string(max_batch)});
    std::printf("served (--threads %s, --max-batch %d):\n", serve_threads.c_str(), max_batch);
    std::printf("%8s %10s %10s %12s %10s %8s %16s\n", "clients", "p50 ms", "p99 ms", "frames/s", "x offline", "errors",
                "model p50/p99 ms");
    for (int clients : max_batch == 1 ? std::vector<int>{1, 4, 16} : std::vector<int>{4, 16}) {
      const int per_client = std::max(8, 96 / clients);
      std::vector<double> latencies, compute;
      std::mutex mutex;
      std::atomic<int> errors{0};
      const std::string target = "/v1/detect?calib_path=" + calib_path;
      {  // warm-up of the connections
        auto c = server.client();
        c.Post(target, body, "application/octet-stream");
      }
      const auto start = Clock::now();
      std::vector<std::thread> threads;
      for (int t = 0; t < clients; ++t) {
        threads.emplace_back([&] {
          auto c = server.client();
          c.set_keep_alive(true);
          for (int i = 0; i < per_client; ++i) {
            const auto s = Clock::now();
            auto r = c.Post(target, body, "application/octet-stream");
            const double ms = std::chrono::duration<double, std::milli>(Clock::now() - s).count();
            if (!r || r->status != 200) {
              ++errors;
              continue;
            }
            const double server_ms = nlohmann::json::parse(r->body)["timings_ms"]["total"].get<double>();
            std::lock_guard<std::mutex> lock(mutex);
            latencies.push_back(ms);
            compute.push_back(server_ms);
          }
        });
      }
      for (auto& t : threads) t.join();
      const double seconds = std::chrono::duration<double>(Clock::now() - start).count();
      const double rps = latencies.size() / seconds;
      std::printf("%8d %10.1f %10.1f %12.2f %10.2f %8d %9.1f/%.1f\n", clients,
                  voxeld::testing::percentile(latencies, 0.5), voxeld::testing::percentile(latencies, 0.99), rps,
                  rps / offline_rps, errors.load(), voxeld::testing::percentile(compute, 0.5),
                  voxeld::testing::percentile(compute, 0.99));
    }
  }
  return 0;
}
