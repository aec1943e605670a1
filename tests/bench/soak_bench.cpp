// Soak: the real server for a long run (VOXELD_SOAK_MINUTES, default 30) with 16 clients posting real frames
// (the 18 frames of kitti val.txt + kitti_extra, octet-stream bodies with their calibration, round robin) while a
// train job runs in the server's job runner (one replaced by the next as it finishes). Prints one line a minute:
// requests, errors, p50 / p99 latency, the server's resident memory (VmRSS of the server and of its job processes)
// and the job's progress; then the drift of p50 and RSS between the first and last minutes (aim: within 5%) and
// the error count (aim: 0). Not part of the test run: it takes the whole half hour.
#include <signal.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>
#include <vector>

#include "support/server_process.h"
#include "support/test_support.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

using Clock = std::chrono::steady_clock;
const std::string kShared = VOXELD_SHARED_DIR;
const std::string kModel = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_real_roi.ckpt";
const std::string kKey = "soak-key";
const httplib::Headers kAuth = {{"Authorization", "Bearer " + kKey}};

std::vector<std::string> read_ids(const std::string& path) {
  std::vector<std::string> ids;
  std::ifstream in(path);
  for (std::string id; in >> id;) ids.push_back(id);
  return ids;
}

// VmRSS of a process in MiB (0 when it is gone).
double rss_mib(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  for (std::string line; std::getline(in, line);) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  }
  return 0;
}

// The processes below the server (its job processes and theirs), read from /proc.
std::vector<pid_t> descendants_of(pid_t parent) {
  std::vector<pid_t> out;
  for (const auto& entry : fs::directory_iterator("/proc")) {
    const std::string name = entry.path().filename();
    if (name.empty() || !std::all_of(name.begin(), name.end(), ::isdigit)) continue;
    std::ifstream stat(entry.path() / "stat");
    std::string line;
    if (!std::getline(stat, line)) continue;
    const auto close = line.rfind(')');  // the command name may hold spaces
    if (close == std::string::npos) continue;
    std::istringstream rest(line.substr(close + 2));
    std::string state;
    long ppid = 0;
    rest >> state >> ppid;
    if (ppid == parent) {
      out.push_back(static_cast<pid_t>(std::stol(name)));
      for (pid_t grandchild : descendants_of(out.back())) out.push_back(grandchild);
    }
  }
  return out;
}

// Ctrl-C or SIGTERM ends the run at the next second, with the server stopped and the figures so far printed (the
// default action would leave the server and its job running).
std::atomic<bool> g_interrupted{false};
void on_signal(int) {
  g_interrupted = true;
}

struct Frame {
  std::string body;    // the .bin
  std::string target;  // /v1/detect?calib_path=...
};

}  // namespace

int main() {
  const std::string kitti = kShared + "/kitti", extra = kShared + "/kitti_extra";
  if (!fs::exists(kitti + "/ImageSets/val.txt") || !fs::exists(extra)) {
    std::printf("soak bench: SKIP, no %s/ImageSets/val.txt or %s\n", kitti.c_str(), extra.c_str());
    return 0;
  }
  const double minutes = std::getenv("VOXELD_SOAK_MINUTES") ? std::atof(std::getenv("VOXELD_SOAK_MINUTES")) : 30.0;
  const int clients = std::getenv("VOXELD_SOAK_CLIENTS") ? std::atoi(std::getenv("VOXELD_SOAK_CLIENTS")) : 16;

  std::vector<Frame> frames;
  for (const auto& [root, list] :
       {std::pair{kitti, std::string("val.txt")}, std::pair{extra, std::string("all.txt")}}) {
    for (const auto& id : read_ids(root + "/ImageSets/" + list)) {
      frames.push_back({voxeld::testing::read_text(root + "/training/velodyne/" + id + ".bin"),
                        "/v1/detect?calib_path=" + root + "/training/calib/" + id + ".txt"});
    }
  }

  signal(SIGINT, on_signal);
  signal(SIGTERM, on_signal);
  voxeld::testing::TempDir state;
  voxeld::testing::ServerProcess server({"--model", kModel, "--data-root", kShared, "--state-dir", state.file("s"),
                                         "--api-key", kKey, "--threads", "2", "--http-threads", "16", "--queue", "32",
                                         "--job-threads", "1"});
  const pid_t server_pid = server.pid();
  std::printf("soak: %.0f min, %d clients, %zu real frames round robin, a train job running (server pid %d)\n", minutes,
              clients, frames.size(), server_pid);

  // The train job: SynthKITTI frames, enough epochs to outlast a minute or two; replaced when it ends.
  const json train = {{"kind", "train"},
                      {"data", json::array({{{"synthkitti", {{"frames", 16}, {"seed", 7}}}}})},
                      {"epochs", 200},
                      {"checkpoint_minutes", 1},
                      {"seed", 1}};
  std::atomic<long> job_id{0};
  std::atomic<int> jobs_started{0};
  auto submit_job = [&](httplib::Client& c) {
    auto r = c.Post("/v1/jobs", kAuth, train.dump(), "application/json");
    if (!r || r->status != 201) {
      std::printf("soak: job submit failed: %s\n", r ? r->body.c_str() : "no answer");
      return;
    }
    job_id = json::parse(r->body)["id"].get<long>();
    ++jobs_started;
  };
  {
    auto c = server.client();
    submit_job(c);
  }

  std::mutex mutex;
  std::vector<double> minute_latencies;
  long minute_errors = 0, total_errors = 0, total_requests = 0;
  std::string last_error;
  std::atomic<bool> stop{false};
  std::vector<std::thread> threads;
  for (int t = 0; t < clients; ++t) {
    threads.emplace_back([&, t] {
      auto c = server.client();
      c.set_keep_alive(true);
      for (size_t i = t; !stop; i += clients) {
        const Frame& f = frames[i % frames.size()];
        const auto s = Clock::now();
        auto r = c.Post(f.target, f.body, "application/octet-stream");
        const double ms = std::chrono::duration<double, std::milli>(Clock::now() - s).count();
        std::lock_guard<std::mutex> lock(mutex);
        ++total_requests;
        if (!r || r->status != 200) {
          ++minute_errors;
          ++total_errors;
          last_error = (r ? std::to_string(r->status) + " " + r->body.substr(0, 200) : httplib::to_string(r.error())) +
                       " after " + std::to_string(static_cast<int>(ms)) + " ms, client " + std::to_string(t) +
                       ", request " + std::to_string(i / clients);
          continue;
        }
        minute_latencies.push_back(ms);
      }
    });
  }

  struct Minute {
    double p50, p99, server_rss, jobs_rss;
  };
  std::vector<Minute> rows;
  std::printf("%6s %9s %7s %9s %9s %12s %12s %s\n", "minute", "requests", "errors", "p50 ms", "p99 ms", "server MiB",
              "jobs MiB", "job");
  const auto start = Clock::now();
  auto monitor = server.client();
  for (int m = 1; m <= static_cast<int>(minutes + 0.5); ++m) {
    while (Clock::now() < start + std::chrono::seconds(60 * m) && !g_interrupted)
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    if (g_interrupted) break;
    std::vector<double> latencies;
    long errors = 0;
    std::string error_text;
    {
      std::lock_guard<std::mutex> lock(mutex);
      latencies.swap(minute_latencies);
      errors = minute_errors;
      minute_errors = 0;
      error_text.swap(last_error);
    }
    double jobs_rss = 0;
    for (pid_t child : descendants_of(server_pid)) jobs_rss += rss_mib(child);
    std::string job_text = "-";
    if (auto r = monitor.Get("/v1/jobs/" + std::to_string(job_id.load())); r && r->status == 200) {
      const json j = json::parse(r->body);
      job_text = std::to_string(job_id.load()) + " " + j.value("state", std::string("?"));
      const json& p = j["progress"];
      if (p.is_object() && p.contains("epoch")) {
        char buffer[96];
        std::snprintf(buffer, sizeof(buffer), " epoch %d/%d step %d/%d", p["epoch"].get<int>(), p["epochs"].get<int>(),
                      p["step"].get<int>(), p["steps"].get<int>());
        job_text += buffer;
      }
      const std::string job_state = j.value("state", std::string());
      if (job_state != "queued" && job_state != "running") submit_job(monitor);
    }
    const Minute row{voxeld::testing::percentile(latencies, 0.5), voxeld::testing::percentile(latencies, 0.99),
                     rss_mib(server_pid), jobs_rss};
    rows.push_back(row);
    std::printf("%6d %9zu %7ld %9.1f %9.1f %12.1f %12.1f %s\n", m, latencies.size(), errors, row.p50, row.p99,
                row.server_rss, row.jobs_rss, job_text.substr(0, 160).c_str());
    if (!error_text.empty()) std::printf("       last error: %s\n", error_text.c_str());
    std::fflush(stdout);
  }
  stop = true;
  for (auto& t : threads) t.join();
  if (auto r = monitor.Delete("/v1/jobs/" + std::to_string(job_id.load()), kAuth); !r) {
    std::printf("soak: cancelling the job got no answer\n");
  }

  if (rows.size() >= 2) {
    // The first minute holds the warm-up (the model's first passes, the allocator growing): drift is measured from
    // the second minute to the last.
    const Minute& first = rows[1];
    const Minute& last = rows.back();
    double rss_min = 1e30, rss_max = 0;
    for (size_t i = 1; i < rows.size(); ++i) {
      rss_min = std::min(rss_min, rows[i].server_rss);
      rss_max = std::max(rss_max, rows[i].server_rss);
    }
    std::printf("soak: %ld requests, %ld errors, %d train jobs started\n", total_requests, total_errors,
                jobs_started.load());
    std::printf("soak: minute 2 -> %zu: p50 %.1f -> %.1f ms (x%.3f), p99 %.1f -> %.1f ms (x%.3f)\n", rows.size(),
                first.p50, last.p50, last.p50 / first.p50, first.p99, last.p99, last.p99 / first.p99);
    std::printf("soak: server RSS %.1f -> %.1f MiB (x%.3f), range over minutes 2-%zu %.1f-%.1f MiB (%.1f%%)\n",
                first.server_rss, last.server_rss, last.server_rss / first.server_rss, rows.size(), rss_min, rss_max,
                100.0 * (rss_max - rss_min) / rss_min);
  }
  return total_errors == 0 ? 0 : 1;
}
