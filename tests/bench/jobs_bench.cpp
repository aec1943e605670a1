// The job store on each engine: SQLite (the embedded file, synchronous=FULL) against PostgreSQL (a real server this
// bench starts, fsync on, on loopback). Prints, for each:
// - submissions a second: JobStore::insert from one connection, and POST /v1/jobs through a real server (which
//   checks the request, the disk and the queue first) from four clients;
// - claims a second: four connections (four replicas) claiming 400 queued jobs at once;
// - /v1/detect latency (p50, mean) of a server on each store, the same frame: detection never touches the store, so
//   the ratio should be 1 within the noise.
// Then the ratios PostgreSQL / SQLite. Skips PostgreSQL, saying so, where it is not installed.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <thread>
#include <vector>

#include "jobs/job_store.h"
#include "support/postgres_server.h"
#include "support/server_process.h"
#include "support/test_support.h"

namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;
const std::string kModel = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt";

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

struct Figures {
  double inserts = 0, posts = 0, claims = 0, detect_p50 = 0, detect_mean = 0;
};

double insert_rate(const std::string& url, int n) {
  voxeld::jobs::JobStore store(url);
  const auto t = Clock::now();
  for (int i = 0; i < n; ++i) store.insert("eval", "{}", 1);
  return n / seconds_since(t);
}

double claim_rate(const std::string& url, int n, int replicas) {
  {
    voxeld::jobs::JobStore store(url);
    for (int i = 0; i < n; ++i) store.insert("eval", "{}", 1);
  }
  std::atomic<int> claimed{0};
  std::vector<std::thread> threads;
  const auto t = Clock::now();
  for (int r = 0; r < replicas; ++r)
    threads.emplace_back([&, r] {
      voxeld::jobs::JobStore store(url);
      while (store.claim("r" + std::to_string(r), 1, 1e12)) ++claimed;
    });
  for (auto& th : threads) th.join();
  const double s = seconds_since(t);
  if (claimed != n) std::printf("  (claimed %d of %d!)\n", claimed.load(), n);
  return n / s;
}

// A server on the store: POST /v1/jobs from four clients (it runs none: --max-jobs 0), then /v1/detect of one frame.
void server_figures(const std::string& url, const std::string& dir, const std::string& data, const std::string& body,
                    Figures& f) {
  voxeld::testing::ServerProcess server({"--model", kModel, "--state-dir", dir, "--jobs-db", url, "--max-jobs", "0",
                                         "--max-queued-jobs", "100000", "--data-root", data, "--threads", "2"});
  const json request = {{"kind", "eval"},
                        {"data", {{"root", data + "/tree"}, {"split", "trainval"}}},
                        {"detections", json::array({{{"root", data + "/tree/training/label_2"}}})},
                        {"plots", false}};
  constexpr int kClients = 4, kEach = 100;
  std::atomic<int> refused{0};
  std::vector<std::thread> clients;
  const auto t = Clock::now();
  for (int c = 0; c < kClients; ++c)
    clients.emplace_back([&] {
      auto client = server.client();
      for (int i = 0; i < kEach; ++i) {
        auto r = client.Post("/v1/jobs", request.dump(), "application/json");
        if (!r || r->status != 201) ++refused;
      }
    });
  for (auto& th : clients) th.join();
  f.posts = kClients * kEach / seconds_since(t);
  if (refused > 0) std::printf("  (%d submissions refused!)\n", refused.load());
  auto client = server.client();
  std::vector<double> ms;
  for (int i = 0; i < 33; ++i) {
    const auto s = Clock::now();
    auto r = client.Post("/v1/detect", body, "application/octet-stream");
    if (!r || r->status != 200) std::printf("  (detect failed)\n");
    if (i >= 3) ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - s).count());  // 3 warm-up
  }
  std::sort(ms.begin(), ms.end());
  f.detect_p50 = ms[ms.size() / 2];
  double sum = 0;
  for (double m : ms) sum += m;
  f.detect_mean = sum / ms.size();
}

void print(const char* name, const Figures& f) {
  std::printf(
      "%-10s inserts %7.0f /s   POST /v1/jobs %6.0f /s   claims (4 replicas) %7.0f /s   detect p50 %6.1f ms  "
      "mean %6.1f ms\n",
      name, f.inserts, f.posts, f.claims, f.detect_p50, f.detect_mean);
}

}  // namespace

int main() {
  voxeld::testing::TempDir dir;
  const std::string data = dir.file("data");
  std::filesystem::create_directories(data);
  const std::string simulate =
      std::string(VOXELD_BINARY) + " simulate --out " + data + "/tree --frames 3 --seed 7 --no-images > /dev/null 2>&1";
  if (std::system(simulate.c_str()) != 0) {
    std::printf("jobs bench: simulate failed\n");
    return 1;
  }
  const std::string body = voxeld::testing::read_text(data + "/tree/training/velodyne/000000.bin");

  Figures sqlite;
  sqlite.inserts = insert_rate("sqlite:" + dir.file("insert.sqlite"), 500);
  sqlite.claims = claim_rate("sqlite:" + dir.file("claim.sqlite"), 400, 4);
  server_figures("sqlite:" + dir.file("server.sqlite"), dir.file("state_sqlite"), data, body, sqlite);
  print("SQLite", sqlite);

  if (voxeld::testing::postgres_bin_dir().empty()) {
    std::printf("PostgreSQL: SKIP, not installed (scripts/install-deps.sh --with-test-tools)\n");
    return 0;
  }
  voxeld::testing::PostgresServer pg(/*fsync=*/true);
  Figures postgres;
  postgres.inserts = insert_rate(pg.create_database("inserts"), 500);
  postgres.claims = claim_rate(pg.create_database("claims"), 400, 4);
  server_figures(pg.create_database("server"), dir.file("state_pg"), data, body, postgres);
  print("PostgreSQL", postgres);
  std::printf("PostgreSQL / SQLite: inserts %.2fx, POST /v1/jobs %.2fx, claims %.2fx, detect p50 %.3fx (aim 1)\n",
              postgres.inserts / sqlite.inserts, postgres.posts / sqlite.posts, postgres.claims / sqlite.claims,
              postgres.detect_p50 / sqlite.detect_p50);
  return 0;
}
