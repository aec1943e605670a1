// Server replicas sharing one job store, through the real servers on loopback: on PostgreSQL (a real server the
// test starts itself: initdb and postgres in a temporary directory, as an unprivileged user) two replicas with one
// shared state directory; on SQLite, the embedded default, the same tests with one replica (restarted where the
// other would take over). A job submitted to one replica runs on a free one and is seen from both; kill -9 of the
// replica running a train job, and the job resumes from its checkpoint and finishes; SIGTERM of it, and the job goes
// to the other at once; 200 jobs submitted concurrently through both run exactly once each.
#include <gtest/gtest.h>
#include <signal.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <thread>

#include "support/job_client.h"
#include "support/postgres_server.h"
#include "support/server_process.h"
#include "support/test_support.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace voxeld {
namespace {

using testing::get_job;
using testing::wait_for;

const std::string kModel = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt";
const std::string kKey = "cluster-key";
const httplib::Headers kAuth = {{"Authorization", "Bearer " + kKey}};

json submit(httplib::Client& c, const json& request) {
  return testing::submit_job(c, kAuth, request);
}

json get_json(httplib::Client& c, const std::string& path) {
  auto r = c.Get(path);
  if (!r || r->status != 200) throw std::runtime_error("GET " + path + " failed" + (r ? ": " + r->body : ""));
  return json::parse(r->body);
}

bool finished(const json& j) {
  return j["finished_at"].is_number();
}

class Cluster : public ::testing::TestWithParam<std::string> {
 protected:
  void SetUp() override {
    if (!fs::exists(kModel)) GTEST_SKIP() << "no model at " << kModel;
    if (postgres()) {
      if (testing::postgres_bin_dir().empty())
        GTEST_SKIP() << "PostgreSQL is not installed (initdb not found): scripts/install-deps.sh --with-test-tools";
      pg_ = std::make_unique<testing::PostgresServer>();
      url_ = pg_->create_database("voxeld");
    } else {
      url_ = "sqlite:" + dir_.file("state/jobs.sqlite");
    }
    // A small SynthKITTI tree in the data root, and its labels as detections (score 1): an eval job of given
    // detections is one step of the torch-free front, milliseconds, so 200 of them test the scheduling alone.
    fs::create_directories(dir_.file("data"));
    const std::string simulate = std::string(VOXELD_BINARY) + " simulate --out " + dir_.file("data/tree") +
                                 " --frames 3 --seed 7 --no-images > /dev/null 2>&1";
    ASSERT_EQ(std::system(simulate.c_str()), 0);
    fs::create_directories(dir_.file("data/dets"));
    for (const auto& e : fs::directory_iterator(dir_.file("data/tree/training/label_2"))) {
      std::ifstream in(e.path());
      std::ofstream out(dir_.file("data/dets/" + e.path().filename().string()));
      std::string line;
      while (std::getline(in, line))
        if (line.rfind("DontCare", 0) != 0) out << line << " 1.0\n";
    }
  }
  bool postgres() const { return GetParam() == "postgresql"; }

  std::unique_ptr<testing::ServerProcess> replica(const std::string& name, int max_jobs = 2, int lease_s = 3) {
    return std::make_unique<testing::ServerProcess>(std::vector<std::string>{
        "--model", kModel, "--api-key", kKey, "--state-dir", dir_.file("state"), "--jobs-db", url_, "--replica-id",
        name, "--job-lease-seconds", std::to_string(lease_s), "--max-jobs", std::to_string(max_jobs),
        "--max-queued-jobs", "1000", "--data-root", dir_.file("data")});
  }
  // Both replicas on PostgreSQL, the one on SQLite.
  std::vector<std::unique_ptr<testing::ServerProcess>> replicas(int max_jobs) {
    std::vector<std::unique_ptr<testing::ServerProcess>> out;
    out.push_back(replica("a", max_jobs));
    if (postgres()) out.push_back(replica("b", max_jobs));
    return out;
  }
  json eval_request() const {
    return {{"kind", "eval"},
            {"data", {{"root", dir_.file("data/tree")}, {"split", "trainval"}}},
            {"detections", json::array({{{"root", dir_.file("data/dets")}}})},
            {"classes", {"Car"}},
            {"plots", false}};
  }
  std::string job_dir(long id) const { return dir_.file("state/jobs/" + std::to_string(id)); }

  testing::TempDir dir_;
  std::unique_ptr<testing::PostgresServer> pg_;
  std::string url_;
};

json train_request(int frames, int epochs) {
  return {{"kind", "train"},
          {"data", json::array({{{"synthkitti", {{"frames", frames}, {"seed", 4}}}}})},
          {"epochs", epochs},
          {"seed", 1}};
}

// A job submitted to A runs on the replica that is free, and every replica shows it the same; a job running on one
// replica is cancelled through the other; /v1/cluster lists the replicas and the lease.
TEST_P(Cluster, AJobRunsOnAFreeReplicaAndIsSeenFromEvery) {
  auto servers = replicas(1);
  auto a = servers.front()->client();
  // The train job occupies one replica (each runs one job at a time) ...
  const long train = submit(a, train_request(8, 200))["id"];
  const json running = wait_for(
      a, train, [](const json& j) { return j["state"] == "running" && j["progress"]["step_name"] == "train"; }, 120);
  const std::string busy = running["replica"];
  // ... so the eval job, submitted to the same replica, runs on the free one (on SQLite: after the train job
  // stops, the one replica being busy).
  const long eval = submit(a, eval_request())["id"];
  if (postgres()) {
    const json done = wait_for(a, eval, finished, 60);
    EXPECT_EQ(done["state"], "succeeded") << done.dump(2);
    EXPECT_NE(done["replica"], busy);
    EXPECT_GT(done["summary"]["mean_frame_iou"].get<double>(), 0.999) << done.dump(2);  // the labels themselves
  }
  for (auto& s : servers) {
    auto c = s->client();
    const json cluster = get_json(c, "/v1/cluster");
    EXPECT_EQ(cluster["shared"], postgres());
    EXPECT_EQ(cluster["replicas"].size(), servers.size()) << cluster.dump(2);
    for (const json& r : cluster["replicas"]) EXPECT_TRUE(r["alive"].get<bool>()) << cluster.dump(2);
    ASSERT_EQ(cluster["leases"].size(), 1u) << cluster.dump(2);
    EXPECT_EQ(cluster["leases"][0]["job"], train);
    EXPECT_EQ(cluster["leases"][0]["replica"], busy);
    // The same records from every replica.
    const json job = get_job(c, train);
    EXPECT_EQ(job["state"], "running");
    EXPECT_EQ(job["replica"], busy);
    EXPECT_EQ(job["progress"]["step_name"], "train");
    EXPECT_EQ(get_json(c, "/v1/jobs")["jobs"].size(), 2u);
  }
  // voxeld-client's view of it, from the last replica.
  const testing::RunResult client = testing::run_command(
      VOXELD_CLIENT, "--url http://127.0.0.1:" + std::to_string(servers.back()->port()) + " jobs cluster");
  EXPECT_EQ(client.exit_code, 0) << client.output;
  const std::string& table = client.output;
  EXPECT_NE(table.find(postgres() ? "(shared)" : "(this server's own)"), std::string::npos) << table;
  for (const char* name : {"a", "b"}) {
    if (std::string(name) == "b" && !postgres()) continue;
    EXPECT_NE(table.find("\n  " + std::string(name) + " "), std::string::npos) << table;
  }
  EXPECT_NE(table.find("running " + std::to_string(train)), std::string::npos) << table;
  // Cancelled through the last replica (on PostgreSQL, the one not running it): the owner stops it.
  auto last = servers.back()->client();
  auto r = last.Delete("/v1/jobs/" + std::to_string(train), kAuth);
  ASSERT_EQ(r->status, 202) << r->body;
  const json cancelled = wait_for(a, train, finished, 60);
  EXPECT_EQ(cancelled["state"], "cancelled") << cancelled.dump(2);
  const json done = wait_for(last, eval, finished, 60);
  EXPECT_EQ(done["state"], "succeeded") << done.dump(2);
}

// kill -9 of the replica running a train job: on PostgreSQL the other takes the job once its lease lapses and
// resumes it from its checkpoint; on SQLite the restarted server shows it interrupted and resume finishes it.
TEST_P(Cluster, KillNineOfTheReplicaRunningATrainJobAndItResumesFromItsCheckpoint) {
  auto servers = replicas(1);
  auto a = servers.front()->client();
  const long id = submit(a, train_request(16, 3))["id"];
  const json first = wait_for(
      a, id, [](const json& j) { return j["progress"].value("epochs_done", json::array()).size() >= 1; }, 180);
  const std::string owner = first["replica"];
  const size_t victim = owner == "a" ? 0 : 1;
  EXPECT_TRUE(WIFSIGNALED(servers[victim]->signal_and_wait(SIGKILL)));
  servers[victim].reset();
  if (postgres()) {
    auto other = servers[1 - victim]->client();
    const json j = wait_for(other, id, finished, 300);
    ASSERT_EQ(j["state"], "succeeded") << j.dump(2);
    EXPECT_NE(j["replica"], owner);
    EXPECT_EQ(j["runs"], 2);
  } else {
    servers[0] = replica("a");
    auto c = servers[0]->client();
    EXPECT_EQ(get_job(c, id)["state"], "interrupted");
    auto r = c.Post("/v1/jobs/" + std::to_string(id) + "/resume", kAuth, "", "application/json");
    ASSERT_EQ(r->status, 200) << r->body;
    const json j = wait_for(c, id, finished, 300);
    ASSERT_EQ(j["state"], "succeeded") << j.dump(2);
    EXPECT_EQ(j["runs"], 2);
  }
  auto c = (servers[0] ? servers[0] : servers[1])->client();
  const json j = get_job(c, id);
  ASSERT_EQ(j["epochs"].size(), 3u);  // the epoch done before the kill kept, not trained again
  for (int e = 0; e < 3; ++e) EXPECT_EQ(j["epochs"][e]["epoch"], e + 1);
  const std::string log = c.Get("/v1/jobs/" + std::to_string(id) + "/log")->body;
  EXPECT_NE(log.find("--resume"), std::string::npos);
}

// SIGTERM of the replica running a train job (a rolling update): its step checkpoints, the job goes straight back
// to the queue, and the other replica resumes it without waiting for a lease to lapse. (On SQLite the one server
// leaves it interrupted: Jobs.SigtermOfTheServerLeavesARunningJobResumable.)
TEST_P(Cluster, SigtermOfAReplicaHandsItsRunningJobToAnother) {
  if (!postgres()) GTEST_SKIP() << "one server on SQLite: tests/integration/jobs_test.cpp covers its SIGTERM";
  auto servers = replicas(1);
  auto a = servers.front()->client();
  const long id = submit(a, train_request(16, 3))["id"];
  const json first = wait_for(
      a, id, [](const json& j) { return j["progress"].value("epochs_done", json::array()).size() >= 1; }, 180);
  const size_t owner = first["replica"] == "a" ? 0 : 1;
  const int status = servers[owner]->stop_and_wait();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  auto other = servers[1 - owner]->client();
  const json handed = get_job(other, id);
  EXPECT_TRUE(handed["state"] == "queued" || handed["replica"] != first["replica"]) << handed.dump(2);
  const json j = wait_for(other, id, finished, 300);
  ASSERT_EQ(j["state"], "succeeded") << j.dump(2);
  EXPECT_EQ(j["runs"], 2);
  EXPECT_EQ(j["epochs"].size(), 3u);
}

// The database goes away and comes back: job routes answer 503 with Retry-After meanwhile, detection goes on, and
// the job routes answer again once it is back; a replica restarted under the same id gives its previous life's
// running job back to the queue, and it finishes.
TEST_P(Cluster, TheDatabaseGoingAwayStopsJobRoutesNotDetection) {
  if (!postgres()) GTEST_SKIP() << "SQLite is a file of the server: nothing goes away without the server";
  auto server = replica("a", 1, 60);  // a lease far longer than the test waits: only the restart can free the job
  auto c = server->client();
  const long id = submit(c, train_request(8, 200))["id"];
  wait_for(
      c, id, [](const json& j) { return j["state"] == "running" && j["progress"]["step_name"] == "train"; }, 120);
  pg_->stop();
  auto r = c.Get("/v1/jobs");
  ASSERT_EQ(r->status, 503) << r->body;
  EXPECT_EQ(json::parse(r->body)["error"]["type"], "unavailable");
  EXPECT_EQ(r->get_header_value("Retry-After"), "5");
  const std::string cloud = testing::read_text(dir_.file("data/tree/training/velodyne/000000.bin"));
  r = c.Post("/v1/detect", cloud, "application/octet-stream");
  EXPECT_EQ(r->status, 200) << r->body;
  pg_->restart();
  r = c.Get("/v1/jobs/" + std::to_string(id));
  ASSERT_EQ(r->status, 200) << r->body;
  // kill -9 and a new process under the same --replica-id, at once (before the lease lapses).
  EXPECT_TRUE(WIFSIGNALED(server->signal_and_wait(SIGKILL)));
  server = replica("a", 1, 60);
  auto again = server->client();
  const json queued = wait_for(
      again, id, [](const json& j) { return j["runs"] == 2 && j["state"] == "running"; }, 30);
  EXPECT_EQ(queued["replica"], "a");
  auto stop = again.Delete("/v1/jobs/" + std::to_string(id), kAuth);
  EXPECT_EQ(stop->status, 202) << stop->body;
  EXPECT_EQ(wait_for(again, id, finished, 60)["state"], "cancelled");
}

// 200 jobs posted at once by eight clients through every replica: 200 records with distinct ids, each run exactly
// once (one run, one step) and succeeded; on PostgreSQL both replicas ran some.
TEST_P(Cluster, TwoHundredJobsSubmittedConcurrentlyEachRunExactlyOnce) {
  auto servers = replicas(4);
  constexpr int kClients = 8, kEach = 25;
  std::vector<std::vector<long>> ids(kClients);
  std::atomic<int> refused{0};
  std::vector<std::thread> clients;
  for (int t = 0; t < kClients; ++t) {
    clients.emplace_back([&, t] {
      auto c = servers[static_cast<size_t>(t) % servers.size()]->client();
      for (int i = 0; i < kEach; ++i) {
        auto r = c.Post("/v1/jobs", kAuth, eval_request().dump(), "application/json");
        if (r && r->status == 201)
          ids[static_cast<size_t>(t)].push_back(json::parse(r->body)["id"].get<long>());
        else
          ++refused;
      }
    });
  }
  for (auto& th : clients) th.join();
  EXPECT_EQ(refused.load(), 0);
  std::set<long> all;
  for (const auto& v : ids) all.insert(v.begin(), v.end());
  ASSERT_EQ(all.size(), static_cast<size_t>(kClients * kEach));
  auto c = servers.back()->client();
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(240);
  json jobs;
  while (std::chrono::steady_clock::now() < end) {
    jobs = get_json(c, "/v1/jobs")["jobs"];
    size_t done = 0;
    for (const json& j : jobs) done += finished(j) ? 1 : 0;
    if (done == all.size()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(250));
  }
  ASSERT_EQ(jobs.size(), all.size());
  std::map<std::string, int> by_replica;
  for (const json& j : jobs) {
    EXPECT_TRUE(all.count(j["id"].get<long>())) << j["id"];
    EXPECT_EQ(j["state"], "succeeded") << j.dump(2);
    EXPECT_EQ(j["runs"], 1) << j.dump(2);
    ASSERT_EQ(j["steps"].size(), 1u) << j.dump(2);  // one start of its one step
    EXPECT_EQ(j["steps"][0]["outcome"], "succeeded");
    ++by_replica[j["replica"].get<std::string>()];
  }
  std::printf("jobs run by replica:");
  for (const auto& [name, n] : by_replica) std::printf(" %s %d", name.c_str(), n);
  std::printf("\n");
  EXPECT_EQ(by_replica.size(), servers.size());
}

INSTANTIATE_TEST_SUITE_P(JobStore, Cluster, ::testing::Values("sqlite", "postgresql"),
                         [](const ::testing::TestParamInfo<std::string>& p) { return p.param; });

}  // namespace
}  // namespace voxeld
