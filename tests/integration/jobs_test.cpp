// Training and evaluation jobs through the real server on loopback: a train job on a tiny SynthKITTI set that
// finishes and whose checkpoint is then served and evaluated; cancellation; kill -9 of the server during a job,
// restart, the job interrupted, resumed and finished; SIGTERM leaving a job resumable; a job whose process dies
// failing without taking the server down; the concurrency limit; auth.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/resource.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <random>
#include <thread>

#include "support/job_client.h"
#include "support/server_process.h"
#include "support/test_support.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace voxeld {
namespace {

using testing::get_job;
using testing::wait_for;

const std::string kModel = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt";
const std::string kKey = "jobs-key";
const httplib::Headers kAuth = {{"Authorization", "Bearer " + kKey}};

std::unique_ptr<testing::ServerProcess> start(const std::string& state_dir, std::vector<std::string> extra = {}) {
  std::vector<std::string> args = {"--model", kModel, "--api-key", kKey, "--state-dir", state_dir};
  args.insert(args.end(), extra.begin(), extra.end());
  return std::make_unique<testing::ServerProcess>(args);
}

json train_request(int frames, int epochs, bool with_val = false) {
  json r = {{"kind", "train"},
            {"data", json::array({{{"synthkitti", {{"frames", frames}, {"seed", 4}}}}})},
            {"epochs", epochs},
            {"seed", 1}};
  if (with_val) r["val"] = json::array({{{"synthkitti", {{"frames", frames}, {"seed", 4}}}}});
  return r;
}

// A train request run as two data-parallel ranks at one frame each a step.
json two_worker_request(int frames, int epochs) {
  json r = train_request(frames, epochs);
  r["workers"] = 2;
  r["batch_size"] = 1;
  return r;
}

json submit(httplib::Client& c, const json& request) {
  return testing::submit_job(c, kAuth, request);
}

bool state_is(const json& j, const std::string& s) {
  return j["state"] == s;
}

// The train step has taken its first optimiser step (so it is past start-up and handles SIGTERM).
bool training(const json& j) {
  return state_is(j, "running") && j["progress"]["step_name"] == "train" && j["progress"].contains("step");
}

// Processes whose command line names the job's directory: its steps.
std::vector<pid_t> job_processes(const std::string& job_dir) {
  std::vector<pid_t> out;
  for (const auto& e : fs::directory_iterator("/proc")) {
    const std::string name = e.path().filename().string();
    if (name.find_first_not_of("0123456789") != std::string::npos) continue;
    std::ifstream in(e.path() / "cmdline");
    std::string cmd((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (cmd.find(job_dir + "/") != std::string::npos) {
      out.push_back(std::stoi(name));
    }
  }
  return out;
}

bool wait_no_processes(const std::string& job_dir, double seconds) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < end) {
    if (job_processes(job_dir).empty()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return false;
}

// A Car eval job over `data`, submitted and waited for (at most 240 s) until it finishes.
json finished_car_eval(httplib::Client& c, const json& data) {
  const long id = submit(c, {{"kind", "eval"}, {"data", data}, {"classes", {"Car"}}})["id"];
  return wait_for(
      c, id, [](const json& j) { return j["finished_at"].is_number(); }, 240);
}

class Jobs : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(kModel)) GTEST_SKIP() << "no model at " << kModel;
  }
  std::string job_dir(long id) const { return state_.file("state/jobs/" + std::to_string(id)); }
  testing::TempDir state_;
};

TEST_F(Jobs, TrainJobFinishesAndItsCheckpointIsServedAndEvaluated) {
  auto server = start(state_.file("state"));
  auto c = server->client();
  const json job = submit(c, train_request(10, 1, true));
  const long id = job["id"];
  EXPECT_EQ(job["kind"], "train");
  const json done = wait_for(
      c, id, [](const json& j) { return j["finished_at"].is_number(); }, 240);
  ASSERT_EQ(done["state"], "succeeded") << done.dump(2);
  EXPECT_EQ(done["runs"], 1);
  EXPECT_DOUBLE_EQ(done["progress"]["fraction"].get<double>(), 1.0);
  ASSERT_FALSE(done["loss_history"].empty());
  EXPECT_EQ(done["loss_history"][0]["split"], "train");
  EXPECT_GT(done["loss_history"][0]["total"].get<double>(), 0.0);
  // The default config is two-stage: the RoI head's losses are in the history and the progress.
  EXPECT_EQ(done["request"]["config"], "cpu_default_roi");
  EXPECT_GT(done["loss_history"][0]["roi_confidence"].get<double>(), 0.0) << done["loss_history"][0].dump();
  EXPECT_TRUE(done["progress"]["loss"].contains("roi_regression")) << done["progress"].dump();
  ASSERT_EQ(done["epochs"].size(), 1u);
  EXPECT_TRUE(done["epochs"][0].contains("val_loss"));  // validated on the val split
  EXPECT_TRUE(done["epochs"][0]["car_moderate"].contains("3d_ap40"));
  const std::string ckpt = done["checkpoint"];
  EXPECT_TRUE(fs::exists(ckpt));
  // Its steps with their commands, times and outcomes: the set simulated once (val is the same set), then train.
  ASSERT_EQ(done["steps"].size(), 2u) << done["steps"].dump(2);
  EXPECT_EQ(done["steps"][0]["name"], "simulate");
  EXPECT_EQ(done["steps"][1]["name"], "train");
  for (const json& step : done["steps"]) {
    EXPECT_EQ(step["outcome"], "succeeded");
    EXPECT_GT(step["seconds"].get<double>(), 0.0);
    EXPECT_EQ(step["command"].get<std::string>().rfind("voxeld ", 0), 0u) << step["command"];
  }
  EXPECT_NE(done["steps"][1]["command"].get<std::string>().find("--epochs 1"), std::string::npos);
  // SynthKITTI sets live in the state directory, shared by the jobs that name them.
  EXPECT_TRUE(fs::exists(state_.file("state/datasets/synthkitti_f10_s4_v0.200/ImageSets/val.txt")));

  auto arts = c.Get("/v1/jobs/" + std::to_string(id) + "/artifacts");
  ASSERT_EQ(arts->status, 200) << arts->body;
  std::vector<std::string> names;
  const json listing = json::parse(arts->body);
  for (const json& a : listing["artifacts"]) names.push_back(a["name"]);
  for (const char* expected :
       {"train/latest.ckpt", "train/epoch_1.ckpt", "train/losses.csv", "train/losses.png", "job.log"}) {
    EXPECT_NE(std::find(names.begin(), names.end(), expected), names.end()) << expected;
  }
  auto png = c.Get("/v1/jobs/" + std::to_string(id) + "/artifacts/train/losses.png");
  ASSERT_EQ(png->status, 200);
  EXPECT_EQ(png->get_header_value("Content-Type"), "image/png");
  EXPECT_EQ(png->body.substr(1, 3), "PNG");

  // Evaluated: an eval job of the served (committed) model on the same set's val split. (One epoch on 8 frames
  // detects nothing yet, and the devkit evaluates no curve without detections.)
  json eval_req = {{"kind", "eval"},
                   {"data", {{"synthkitti", {{"frames", 10}, {"seed", 4}}}, {"split", "val"}}},
                   {"classes", {"Car"}}};
  const long eval_id = submit(c, eval_req)["id"];
  const json ev = wait_for(
      c, eval_id, [](const json& j) { return j["finished_at"].is_number(); }, 120);
  ASSERT_EQ(ev["state"], "succeeded") << ev.dump(2);
  ASSERT_TRUE(ev["report"].is_object());
  EXPECT_TRUE(ev["report"]["strict"]["Car"]["3d"]["moderate"].contains("AP40"));
  EXPECT_TRUE(ev["report"]["strict"]["Car"]["3d"]["moderate"].contains("AP11"));
  EXPECT_TRUE(ev["summary"]["classes"]["Car"]["bev"].contains("AP40"));
  EXPECT_EQ(ev["report"]["frames"], 2);  // 10 frames, val fraction 0.2
  // The train job simulated that set already: the eval job detects and scores, it does not simulate again.
  ASSERT_EQ(ev["steps"].size(), 2u) << ev["steps"].dump(2);
  EXPECT_EQ(ev["steps"][0]["name"], "detect");
  EXPECT_EQ(ev["steps"][1]["name"], "eval");
  EXPECT_EQ(ev["request"]["model"], kModel);
  // The train job's checkpoint is accepted as an eval model too.
  json job_eval = eval_req;
  job_eval["model"] = {{"job", id}};
  const long job_eval_id = submit(c, job_eval)["id"];
  EXPECT_EQ(get_job(c, job_eval_id)["request"]["model"], ckpt);
  EXPECT_EQ(get_job(c, job_eval_id)["request"]["first_stage_only"], false);
  // first_stage_only and test_time_flip reach the detection step (a one-stage model: the same boxes).
  json first_eval = eval_req;
  first_eval["first_stage_only"] = true;
  first_eval["test_time_flip"] = true;
  const long first_id = submit(c, first_eval)["id"];
  const json first = wait_for(
      c, first_id, [](const json& j) { return j["finished_at"].is_number(); }, 120);
  ASSERT_EQ(first["state"], "succeeded") << first.dump(2);
  EXPECT_EQ(first["request"]["first_stage_only"], true);
  EXPECT_NE(c.Get("/v1/jobs/" + std::to_string(first_id) + "/log")->body.find("--first-stage-only"), std::string::npos);
  EXPECT_EQ(first["request"]["test_time_flip"], true);
  EXPECT_NE(c.Get("/v1/jobs/" + std::to_string(first_id) + "/log")->body.find("--test-time-flip"), std::string::npos);

  // Served: the job's checkpoint replaces the committed model.
  const std::string before = json::parse(c.Get("/v1/models/current")->body)["checksum"];
  auto load = c.Post("/v1/models/load", kAuth, json{{"job", id}}.dump(), "application/json");
  ASSERT_EQ(load->status, 200) << load->body;
  const json current = json::parse(c.Get("/v1/models/current")->body);
  EXPECT_EQ(current["path"], ckpt);
  EXPECT_NE(current["checksum"], before);
  EXPECT_EQ(current["epochs_trained"], 1);
  EXPECT_EQ(current["metrics"]["epochs"].size(), 1u);  // the job's epoch records come with its checkpoint
  auto det = c.Post("/v1/detect", std::string(64 * 16, '\0'), "application/octet-stream");
  ASSERT_EQ(det->status, 200) << det->body;
  EXPECT_EQ(json::parse(det->body)["model"], current["checksum"]);
}

// A three-class train job: its validations carry every class's figures, an eval job scores all three, and its
// checkpoint is served under a name beside the default model, which eval jobs can name as a served model.
TEST_F(Jobs, AThreeClassJobIsScoredForEveryClassAndServedUnderAName) {
  auto server = start(state_.file("state"));
  auto c = server->client();
  json request = train_request(10, 1, true);
  request["config"] = "cpu_three_class_roi";
  request["set"] = {{"aug_bank_objects", 0}};  // the recipe's bank of real objects is not what this test is about
  const long id = submit(c, request)["id"];
  const json done = wait_for(
      c, id, [](const json& j) { return j["finished_at"].is_number(); }, 240);
  ASSERT_EQ(done["state"], "succeeded") << done.dump(2);

  const json& moderate = done["epochs"][0]["moderate"];
  for (const char* cls : {"Car", "Pedestrian", "Cyclist"})
    EXPECT_TRUE(moderate.contains(cls) && moderate[cls].contains("3d_ap40")) << cls << ": " << moderate.dump();

  const json eval_req = {{"kind", "eval"},
                         {"model", {{"job", id}}},
                         {"data", {{"synthkitti", {{"frames", 10}, {"seed", 4}}}, {"split", "trainval"}}}};
  const long eval_id = submit(c, eval_req)["id"];
  const json ev = wait_for(
      c, eval_id, [](const json& j) { return j["finished_at"].is_number(); }, 120);
  ASSERT_EQ(ev["state"], "succeeded") << ev.dump(2);
  // Every class is in the report with its ground-truth counts. The devkit scores a class only where the model
  // detected some of it (a one-epoch model finds no pedestrians): otherwise it is marked not evaluated.
  for (const char* cls : {"Car", "Pedestrian", "Cyclist"}) {
    ASSERT_TRUE(ev["report"]["strict"].contains(cls)) << cls;
    const json& table = ev["report"]["strict"][cls];
    ASSERT_TRUE(table["num_gt"].contains("moderate")) << cls;
    if (table.contains("3d")) {
      EXPECT_TRUE(table["3d"]["moderate"].contains("AP40") && table["3d"]["moderate"].contains("AP11")) << cls;
    } else {
      EXPECT_NE(table["not_evaluated"].dump().find("3d"), std::string::npos) << cls;
    }
  }
  EXPECT_GT(ev["report"]["strict"]["Pedestrian"]["num_gt"]["moderate"].get<int>(), 0);  // these 10 frames hold people
  EXPECT_TRUE(ev["report"]["strict"]["Car"].contains("3d"));

  auto load = c.Post("/v1/models/load", kAuth, json{{"job", id}, {"model", "three"}}.dump(), "application/json");
  ASSERT_EQ(load->status, 200) << load->body;
  const json three = json::parse(load->body);
  EXPECT_EQ(three["name"], "three");
  EXPECT_FALSE(three["default"].get<bool>());
  EXPECT_EQ(three["classes"], json({"Car", "Pedestrian", "Cyclist"}));
  EXPECT_EQ(json::parse(c.Get("/v1/models/current")->body)["classes"], json({"Car"}));  // the default serves on
  auto det = c.Post("/v1/detect?model=three", std::string(64 * 16, '\0'), "application/octet-stream");
  ASSERT_EQ(det->status, 200) << det->body;
  EXPECT_EQ(json::parse(det->body)["model_name"], "three");
  json served_eval = eval_req;
  served_eval["model"] = {{"served", "three"}};
  const json queued = submit(c, served_eval);
  EXPECT_EQ(queued["request"]["model"], done["checkpoint"]);
}

// "workers": 2 runs the train step as two data-parallel ranks (voxeld train --local-ranks 2); the job's checkpoint
// (rank 0's) is then evaluated and served like any other.
TEST_F(Jobs, ATwoWorkerTrainJobFinishesAndItsCheckpointIsServedAndEvaluated) {
  auto server = start(state_.file("state"));
  auto c = server->client();
  json request = two_worker_request(8, 1);
  const json job = submit(c, request);
  const long id = job["id"];
  EXPECT_EQ(job["request"]["workers"], 2);
  const json done = wait_for(
      c, id, [](const json& j) { return j["finished_at"].is_number(); }, 240);
  ASSERT_EQ(done["state"], "succeeded") << done.dump(2);
  ASSERT_EQ(done["steps"].size(), 2u) << done["steps"].dump(2);
  const std::string command = done["steps"][1]["command"];
  EXPECT_NE(command.find("--local-ranks 2"), std::string::npos) << command;
  EXPECT_DOUBLE_EQ(done["progress"]["fraction"].get<double>(), 1.0);
  ASSERT_FALSE(done["loss_history"].empty());
  const std::string log = c.Get("/v1/jobs/" + std::to_string(id) + "/log")->body;
  EXPECT_NE(log.find("on 2 ranks"), std::string::npos) << log;
  EXPECT_NE(log.find("rank 1: "), std::string::npos) << log;

  json eval_req = {{"kind", "eval"},
                   {"model", {{"job", id}}},
                   {"data", {{"synthkitti", {{"frames", 8}, {"seed", 4}}}, {"split", "val"}}},
                   {"classes", {"Car"}}};
  const long eval_id = submit(c, eval_req)["id"];
  const json ev = wait_for(
      c, eval_id, [](const json& j) { return j["finished_at"].is_number(); }, 120);
  ASSERT_EQ(ev["state"], "succeeded") << ev.dump(2);
  EXPECT_TRUE(ev["report"]["strict"]["Car"]["3d"]["moderate"].contains("AP40"));
  auto load = c.Post("/v1/models/load", kAuth, json{{"job", id}}.dump(), "application/json");
  ASSERT_EQ(load->status, 200) << load->body;
  EXPECT_EQ(json::parse(c.Get("/v1/models/current")->body)["path"], done["checkpoint"]);
  auto det = c.Post("/v1/detect", std::string(64 * 16, '\0'), "application/octet-stream");
  ASSERT_EQ(det->status, 200) << det->body;
  // workers is bounded.
  request["workers"] = 17;
  auto bad = c.Post("/v1/jobs", kAuth, request.dump(), "application/json");
  ASSERT_TRUE(bad);
  EXPECT_EQ(bad->status, 422) << bad->body;
  EXPECT_NE(bad->body.find("train job.workers = 17 is outside [1, 16]"), std::string::npos) << bad->body;
}

// A 2-worker job cancelled while it trains: both ranks stop at one step (rank 0 checkpointed), no process is left;
// resumed, the ranks continue from that checkpoint and the job finishes with every epoch recorded.
TEST_F(Jobs, ATwoWorkerTrainJobCancelsAndResumes) {
  auto server = start(state_.file("state"));
  auto c = server->client();
  const long id = submit(c, two_worker_request(8, 6))["id"];
  wait_for(c, id, training, 120);
  auto r = c.Delete("/v1/jobs/" + std::to_string(id), kAuth);
  ASSERT_EQ(r->status, 202) << r->body;
  const json cancelled = wait_for(
      c, id, [](const json& j) { return state_is(j, "cancelled"); }, 60);
  EXPECT_TRUE(wait_no_processes(job_dir(id), 10)) << "a rank outlived the cancel";
  EXPECT_TRUE(fs::exists(job_dir(id) + "/train/latest.ckpt"));
  r = c.Post("/v1/jobs/" + std::to_string(id) + "/resume", kAuth, "", "application/json");
  ASSERT_EQ(r->status, 200) << r->body;
  const json done = wait_for(
      c, id, [](const json& j) { return j["finished_at"].is_number(); }, 240);
  ASSERT_EQ(done["state"], "succeeded") << done.dump(2);
  EXPECT_EQ(done["runs"], 2);
  ASSERT_EQ(done["epochs"].size(), 6u) << done["epochs"].dump();
  const std::string log = c.Get("/v1/jobs/" + std::to_string(id) + "/log")->body;
  EXPECT_NE(log.find("resuming from"), std::string::npos) << log;
  EXPECT_NE(log.find("--local-ranks 2"), std::string::npos) << log;
}

TEST_F(Jobs, CancelStopsARunningJobAtACheckpointAndTheQueueWaitsForTheLimit) {
  auto server = start(state_.file("state"), {"--max-jobs", "1"});
  auto c = server->client();
  const long first = submit(c, train_request(8, 200))["id"];
  const long second = submit(c, train_request(8, 200))["id"];
  const json running = wait_for(c, first, training, 60);
  EXPECT_EQ(get_job(c, second)["state"], "queued");  // --max-jobs 1
  EXPECT_FALSE(job_processes(job_dir(first)).empty());

  auto r = c.Delete("/v1/jobs/" + std::to_string(first));
  EXPECT_EQ(r->status, 401);  // cancelling needs the key
  r = c.Delete("/v1/jobs/" + std::to_string(first), kAuth);
  ASSERT_EQ(r->status, 202) << r->body;
  const json cancelled = wait_for(
      c, first, [](const json& j) { return state_is(j, "cancelled"); }, 60);
  EXPECT_NE(cancelled["error"].get<std::string>().find("cancelled during step 'train'"), std::string::npos);
  EXPECT_TRUE(wait_no_processes(job_dir(first), 10));
  EXPECT_TRUE(fs::exists(job_dir(first) + "/train/latest.ckpt"));  // stopped at a checkpoint
  // The slot is free: the queued job starts; cancelled while running as well.
  wait_for(c, second, training, 60);
  r = c.Delete("/v1/jobs/" + std::to_string(second), kAuth);
  EXPECT_EQ(r->status, 202);
  wait_for(
      c, second, [](const json& j) { return state_is(j, "cancelled"); }, 60);
  r = c.Delete("/v1/jobs/" + std::to_string(second), kAuth);
  EXPECT_EQ(r->status, 409);
  auto metrics = c.Get("/metrics");
  EXPECT_NE(metrics->body.find("voxeld_jobs{state=\"cancelled\"} 2"), std::string::npos) << metrics->body;
}

TEST_F(Jobs, KillNineDuringAJobThenRestartShowsItInterruptedAndResumeFinishesIt) {
  auto server = start(state_.file("state"));
  long id = 0;
  {
    auto c = server->client();
    id = submit(c, train_request(16, 3))["id"];
    // After the first epoch's checkpoint, before the end.
    wait_for(
        c, id, [](const json& j) { return j["progress"].value("epochs_done", json::array()).size() >= 1; }, 180);
  }
  const int status = server->signal_and_wait(SIGKILL);
  EXPECT_TRUE(WIFSIGNALED(status));
  // The step notices its parent died (PR_SET_PDEATHSIG), checkpoints and stops.
  EXPECT_TRUE(wait_no_processes(job_dir(id), 30)) << "job process outlived the server";

  server = start(state_.file("state"));
  auto c = server->client();
  json j = get_job(c, id);
  EXPECT_EQ(j["state"], "interrupted");
  EXPECT_NE(j["error"].get<std::string>().find("server stopped"), std::string::npos) << j.dump();
  EXPECT_GE(j["epochs"].size(), 1u);  // nothing already recorded was lost
  auto r = c.Post("/v1/jobs/" + std::to_string(id) + "/resume", kAuth, "", "application/json");
  ASSERT_EQ(r->status, 200) << r->body;
  j = wait_for(
      c, id, [](const json& v) { return v["finished_at"].is_number(); }, 240);
  ASSERT_EQ(j["state"], "succeeded") << j.dump(2);
  EXPECT_EQ(j["runs"], 2);
  ASSERT_EQ(j["epochs"].size(), 3u);
  for (int e = 0; e < 3; ++e) EXPECT_EQ(j["epochs"][e]["epoch"], e + 1);
  const std::string log = c.Get("/v1/jobs/" + std::to_string(id) + "/log")->body;
  EXPECT_NE(log.find("--resume"), std::string::npos);
}

TEST_F(Jobs, SigtermOfTheServerLeavesARunningJobResumable) {
  auto server = start(state_.file("state"));
  long id = 0;
  {
    auto c = server->client();
    id = submit(c, train_request(8, 200))["id"];
    wait_for(c, id, training, 60);
  }
  const int status = server->stop_and_wait();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  EXPECT_TRUE(job_processes(job_dir(id)).empty());  // the server waited for the step to stop
  server = start(state_.file("state"));
  auto c = server->client();
  const json j = get_job(c, id);
  EXPECT_EQ(j["state"], "interrupted");
  EXPECT_NE(j["error"].get<std::string>().find("the server stopped during step 'train'"), std::string::npos);
  EXPECT_TRUE(fs::exists(job_dir(id) + "/train/latest.ckpt"));
}

TEST_F(Jobs, AJobWhoseProcessDiesFailsAndTheServerKeepsServing) {
  auto server = start(state_.file("state"));
  auto c = server->client();
  const long id = submit(c, train_request(8, 200))["id"];
  wait_for(c, id, training, 60);
  for (pid_t pid : job_processes(job_dir(id))) kill(pid, SIGKILL);  // as the kernel's OOM killer would
  const json j = wait_for(
      c, id, [](const json& v) { return v["finished_at"].is_number(); }, 30);
  EXPECT_EQ(j["state"], "failed");
  EXPECT_NE(j["error"].get<std::string>().find("killed by signal 9"), std::string::npos) << j.dump();
  EXPECT_EQ(c.Get("/ready")->status, 200);
  auto det = c.Post("/v1/detect", std::string(64 * 16, '\0'), "application/octet-stream");
  EXPECT_EQ(det->status, 200);
  // A failed train job can be resumed from its last checkpoint (or from the start when it had none).
  auto r = c.Post("/v1/jobs/" + std::to_string(id) + "/resume", kAuth, "", "application/json");
  EXPECT_EQ(r->status, 200) << r->body;
}

// A state directory whose database was lost (or truncated to zero bytes) keeps its job directories; a new job never
// takes one of their ids, so it never shows another job's checkpoints as its own.
TEST_F(Jobs, ALostDatabaseNeverReusesAJobDirectory) {
  fs::create_directories(state_.file("state/jobs/7/train"));
  testing::write_text(state_.file("state/jobs/7/train/latest.ckpt"), "an old job's checkpoint");
  testing::write_text(state_.file("state/jobs.sqlite"), "");
  auto server = start(state_.file("state"));
  auto c = server->client();
  auto r = c.Post("/v1/jobs", kAuth, train_request(8, 1).dump(), "application/json");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 201) << r->body;
  const long id = json::parse(r->body)["id"].get<long>();
  EXPECT_EQ(id, 8);
  auto artifacts = c.Get("/v1/jobs/" + std::to_string(id) + "/artifacts");
  ASSERT_TRUE(artifacts);
  EXPECT_EQ(artifacts->body.find("an old job"), std::string::npos);
  EXPECT_EQ(c.Get("/v1/jobs/7")->status, 404);
  c.Delete("/v1/jobs/" + std::to_string(id), kAuth);
}

TEST_F(Jobs, BadRequestsAreJsonErrorsNamingTheProblem) {
  auto server = start(state_.file("state"), {"--data-root", state_.path()});
  auto c = server->client();
  auto post = [&](const json& body) { return c.Post("/v1/jobs", kAuth, body.dump(), "application/json"); };
  auto check = [](const httplib::Result& r, int status, const std::string& fragment) {
    ASSERT_TRUE(r);
    EXPECT_EQ(r->status, status) << r->body;
    EXPECT_NE(json::parse(r->body)["error"]["message"].get<std::string>().find(fragment), std::string::npos) << r->body;
  };
  check(c.Post("/v1/jobs", train_request(8, 1).dump(), "application/json"), 401, "Authorization");
  check(post({{"kind", "fly"}}), 400, "'kind' must be");
  check(post({{"kind", "train"}}), 400, "needs 'data'");
  check(post({{"kind", "train"}, {"data", {{{"root", "/etc"}}}}}), 403, "outside the server's data roots");
  check(post({{"kind", "train"}, {"data", {{{"root", state_.path()}}}}}), 422, "data[0].root");
  check(post({{"kind", "train"}, {"data", {{{"synthkitti", {{"frames", 8}}}}}}, {"epochs", 0}}), 422, "epochs");
  check(post({{"kind", "train"}, {"data", {{{"synthkitti", {{"frames", 8}}}}}}, {"set", {{"lr", "fast"}}}}), 422, "lr");
  check(post({{"kind", "train"}, {"data", {{{"synthkitti", {{"frames", 8}}}}}}, {"colour", "red"}}), 400,
        "unknown field 'colour'");
  check(post({{"kind", "eval"}, {"model", {{"job", 4242}}}, {"data", {{"synthkitti", {{"frames", 8}}}}}}), 404,
        "no job 4242");
  check(post({{"kind", "eval"}, {"data", {{"synthkitti", {{"frames", 8}}}}}, {"first_stage_only", "yes"}}), 400,
        "first_stage_only must be true or false");
  check(post({{"kind", "eval"}, {"data", {{"synthkitti", {{"frames", 8}}}}}, {"test_time_flip", 1}}), 400,
        "test_time_flip must be true or false");
  check(c.Post("/v1/jobs/77/resume", kAuth, "", "application/json"), 404, "no job 77");
  // Bank pasting needs a bank of real trees; fine-tuning needs a checkpoint that exists.
  const json synth = {{{"synthkitti", {{"frames", 8}}}}};
  check(post({{"kind", "train"}, {"data", synth}, {"set", {{"aug_bank_objects", 4}}}}), 422, "needs 'bank'");
  check(post({{"kind", "train"}, {"data", synth}, {"set", {{"aug_negative_objects", 2}}}}), 422, "needs 'negatives'");
  check(post({{"kind", "train"}, {"data", synth}, {"negatives", 3}}), 400, "negatives must be a list");
  // Early stopping needs a validation to stop on.
  check(post({{"kind", "train"}, {"data", synth}, {"early_stop", {{"patience", 3}}}}), 422, "early_stop needs 'val'");
  check(post({{"kind", "train"}, {"data", synth}, {"val", synth}, {"early_stop", 3}}), 400, "early_stop must be");
  check(post({{"kind", "train"}, {"data", synth}, {"val", synth}, {"early_stop", {{"patience", 0}}}}), 422,
        "early_stop.patience = 0 is outside [1, 1000]");
  check(post({{"kind", "train"}, {"data", synth}, {"val", synth}, {"early_stop", {{"min_delta", "1"}}}}), 400,
        "early_stop.min_delta must be a number");
  check(post({{"kind", "train"}, {"data", synth}, {"val", synth}, {"early_stop", {{"wait", 3}}}}), 400,
        "early_stop: unknown field 'wait'");
  check(post({{"kind", "train"}, {"config", "cpu_three_class_roi"}, {"data", synth}}), 422,
        "config cpu_three_class_roi with its set) needs 'bank'");
  check(post({{"kind", "train"}, {"data", synth}, {"bank", synth}}), 400, "bank[0] must be a real KITTI tree");
  check(post({{"kind", "train"}, {"data", synth}, {"bank", {{{"root", "/etc"}}}}}), 403, "outside");
  check(post({{"kind", "train"}, {"data", synth}, {"init", {{"name", "nothing.ckpt"}}}}), 404, "nothing.ckpt");
  // Distillation needs its teacher, and a teacher its share.
  check(post({{"kind", "train"}, {"data", synth}, {"set", {{"distill_alpha", 0.5}}}}), 422, "needs 'teacher'");
  check(post({{"kind", "train"}, {"data", synth}, {"teacher", {{"name", "nothing.ckpt"}}}}), 404, "nothing.ckpt");
  check(post({{"kind", "train"}, {"data", synth}, {"set", {{"distill_alpha", 1.5}}}}), 422, "distill_alpha");
  // An empty ImageSets file would run the job on nothing.
  fs::create_directories(state_.file("tree/training/velodyne"));
  fs::create_directories(state_.file("tree/ImageSets"));
  testing::write_text(state_.file("tree/training/velodyne/000000.bin"), std::string(16, '\0'));
  testing::write_text(state_.file("tree/ImageSets/val.txt"), "");
  check(post({{"kind", "eval"}, {"data", {{"root", state_.file("tree")}, {"split", "val"}}}}), 422,
        "ImageSets/val.txt lists no frames");
  // Found by tests/fuzz/job_request_fuzz.cpp: a split name past the file system's limit threw from its checks (500).
  check(post({{"kind", "eval"}, {"data", {{"root", state_.file("tree")}, {"split", std::string(300, 'a')}}}}), 400,
        "data.split must be a name of 1 to 64");
}

// A server started with relative --state-dir and --model-dir: its job steps run inside their job directories, so
// the server hands them absolute paths (a relative state dir once wrote checkpoints under the job directory).
TEST_F(Jobs, RelativeStateAndModelDirectoriesWork) {
  fs::create_directories(state_.file("zoo"));
  fs::copy_file(kModel, state_.file("zoo/cpu_default.ckpt"));
  testing::ServerProcess server(
      {"--model", "zoo/cpu_default.ckpt", "--model-dir", "zoo", "--api-key", kKey, "--state-dir", "state"}, true,
      state_.path());
  auto c = server.client();
  const long train = submit(c, train_request(8, 1))["id"];
  const json trained = wait_for(
      c, train, [](const json& j) { return j["finished_at"].is_number(); }, 240);
  ASSERT_EQ(trained["state"], "succeeded") << trained.dump(2);
  EXPECT_TRUE(fs::exists(state_.file("state/jobs/" + std::to_string(train) + "/train/latest.ckpt")));
  const json set = {{"synthkitti", {{"frames", 8}, {"seed", 4}}}, {"split", "val"}};
  for (const json& model : {json{{"name", "cpu_default.ckpt"}}, json{{"job", train}}, json()}) {
    json request = {{"kind", "eval"}, {"data", set}, {"classes", {"Car"}}};
    if (!model.is_null()) request["model"] = model;  // null: the served model
    const long id = submit(c, request)["id"];
    const json ev = wait_for(
        c, id, [](const json& j) { return j["finished_at"].is_number(); }, 120);
    EXPECT_EQ(ev["state"], "succeeded") << ev.dump(2);
    EXPECT_EQ(ev["request"]["model"].get<std::string>().front(), '/') << ev["request"]["model"];
  }
}

// A full disk (the server under a 2 MB file-size limit: SQLite's write-ahead log reaches it after a few hundred
// records): requests that must store something answer 507 with a JSON body, nothing stored is lost, reads and
// health go on, the outcome of a job that ends meanwhile is kept and written once there is room again.
TEST_F(Jobs, AFullDiskFailsTheWriteNotTheServer) {
  // (A queue that takes every job: the disk, not --max-queued-jobs, is what refuses here.)
  testing::ServerProcess server(
      {"--model", kModel, "--api-key", kKey, "--state-dir", state_.file("state"), "--max-queued-jobs", "100000"}, true,
      "", 2L << 20);
  auto c = server.client();
  auto post = [&](const json& body) { return c.Post("/v1/jobs", kAuth, body.dump(), "application/json"); };
  // One job that runs (its simulate step under the same limit) and a cancelled one, then queued ones until full.
  const json first = json::parse(post(train_request(4, 1))->body);
  const long cancelled = submit(c, train_request(4, 1))["id"];
  ASSERT_EQ(c.Delete("/v1/jobs/" + std::to_string(cancelled), kAuth)->status, 200);
  std::vector<long> accepted = {first["id"].get<long>(), cancelled};
  int status = 0;
  std::string body;
  for (int i = 0; i < 3000 && status != 507; ++i) {
    auto r = post(train_request(4, 1));
    ASSERT_TRUE(r);
    status = r->status, body = r->body;
    if (status == 201) accepted.push_back(json::parse(body)["id"]);
    if (status != 201) break;
  }
  ASSERT_EQ(status, 507) << body;
  const json error = json::parse(body)["error"];
  EXPECT_EQ(error["type"], "insufficient_storage");
  EXPECT_NE(error["message"].get<std::string>().find("SQLite"), std::string::npos) << error;
  // Still serving: health, readiness, detection, and every stored job.
  EXPECT_EQ(c.Get("/health")->status, 200);
  EXPECT_EQ(c.Get("/ready")->status, 200);
  EXPECT_EQ(c.Post("/v1/detect", std::string(64 * 16, '\0'), "application/octet-stream")->status, 200);
  const json listed = json::parse(c.Get("/v1/jobs")->body);
  EXPECT_EQ(listed["jobs"].size(), accepted.size());
  // Other writes refused the same way. An update needs fewer bytes than an insert, so one may still fit: cancel
  // queued jobs, newest first, until a cancel is refused; then resume the cancelled ones until a resume is.
  std::vector<long> cancelled_ids = {cancelled};
  long queued = 0;
  int cancel_status = 0;
  for (size_t k = accepted.size() - 1; k >= 2 && cancel_status != 507; --k) {
    auto del = c.Delete("/v1/jobs/" + std::to_string(accepted[k]), kAuth);
    ASSERT_TRUE(del);
    cancel_status = del->status;
    if (cancel_status == 200) cancelled_ids.push_back(accepted[k]);
    if (cancel_status == 507) queued = accepted[k];
  }
  ASSERT_EQ(cancel_status, 507);
  EXPECT_EQ(get_job(c, queued)["state"], "queued");  // the refused cancel changed nothing
  int resume_status = 0;
  for (long id : cancelled_ids) {
    auto resume = c.Post("/v1/jobs/" + std::to_string(id) + "/resume", kAuth, "", "application/json");
    ASSERT_TRUE(resume);
    resume_status = resume->status;
    if (resume_status == 507) break;
  }
  EXPECT_EQ(resume_status, 507);
  // Room again (the limit lifted): the server writes what it held back and takes jobs again.
  rlimit limit{};
  ASSERT_EQ(prlimit(server.pid(), RLIMIT_FSIZE, nullptr, &limit), 0);
  limit.rlim_cur = limit.rlim_max;
  ASSERT_EQ(prlimit(server.pid(), RLIMIT_FSIZE, &limit, nullptr), 0);
  const json ended = wait_for(
      c, accepted[0], [](const json& j) { return j["finished_at"].is_number(); }, 120);
  EXPECT_NE(ended["state"], "running") << ended.dump();
  auto again = c.Delete("/v1/jobs/" + std::to_string(queued), kAuth);
  EXPECT_EQ(again->status, 200) << again->body;
  EXPECT_EQ(post(train_request(4, 1))->status, 201);
}

// Twenty kill -9 of the server at random moments of its jobs, a restart each time: every accepted job is still
// there, none is left "running", every interrupted one resumes, and the last run finishes what it resumed.
TEST_F(Jobs, TwentyKillNinesLoseNoJobAndEachInterruptedOneResumes) {
  std::mt19937 rng(20);
  std::vector<long> accepted;
  for (int round = 0; round < 20; ++round) {
    auto server = start(state_.file("state"));
    auto c = server->client();
    for (const json& j : json::parse(c.Get("/v1/jobs")->body)["jobs"]) {
      EXPECT_NE(j["state"], "running") << "after a kill, job " << j["id"] << " still shows running";
      if (j["state"] == "interrupted") {
        auto r = c.Post("/v1/jobs/" + std::to_string(j["id"].get<long>()) + "/resume", kAuth, "", "application/json");
        EXPECT_TRUE(r->status == 200 || r->status == 409) << r->body;  // 409: its old step is still stopping
      }
    }
    accepted.push_back(submit(c, train_request(4, 2))["id"]);
    std::this_thread::sleep_for(std::chrono::milliseconds(200 + rng() % 2500));
    EXPECT_TRUE(WIFSIGNALED(server->signal_and_wait(SIGKILL)));
  }
  for (long id : accepted) EXPECT_TRUE(wait_no_processes(job_dir(id), 30)) << "job " << id << " outlived the server";
  auto server = start(state_.file("state"));
  auto c = server->client();
  const json jobs = json::parse(c.Get("/v1/jobs")->body)["jobs"];
  ASSERT_EQ(jobs.size(), accepted.size());  // not one record lost
  std::vector<long> to_finish;
  for (const json& j : jobs) {
    EXPECT_TRUE(j["state"] == "interrupted" || j["state"] == "succeeded" || j["state"] == "queued") << j.dump();
    if (j["state"] == "interrupted") {
      auto r = c.Post("/v1/jobs/" + std::to_string(j["id"].get<long>()) + "/resume", kAuth, "", "application/json");
      ASSERT_EQ(r->status, 200) << r->body;
    }
    if (j["state"] != "succeeded") to_finish.push_back(j["id"]);
  }
  // The last one resumed (or queued) finishes: its run is whole after the kills.
  ASSERT_FALSE(to_finish.empty());
  const json last = wait_for(
      c, to_finish.back(), [](const json& j) { return j["finished_at"].is_number(); }, 600);
  EXPECT_EQ(last["state"], "succeeded") << last.dump(2);
}

// A job database that is not one (overwritten with garbage): the server does not start, and says which file.
TEST_F(Jobs, ADamagedDatabaseIsAClearErrorAtStart) {
  fs::create_directories(state_.file("state"));
  testing::write_text(state_.file("state/jobs.sqlite"), std::string(4096, 'x'));
  const std::string out = state_.file("out.txt");
  const int rc = std::system((std::string(VOXELD_BINARY) + " serve --port 0 --model " + kModel + " --state-dir " +
                              state_.file("state") + " > " + out + " 2>&1")
                                 .c_str());
  EXPECT_TRUE(WIFEXITED(rc) && WEXITSTATUS(rc) != 0);
  const std::string said = testing::read_text(out);
  EXPECT_NE(said.find(state_.file("state/jobs.sqlite")), std::string::npos) << said;
  EXPECT_NE(said.find("not a database"), std::string::npos) << said;
}

// One eval job over several KITTI trees (the real frames of other drives): a detection step each and one
// evaluation of all their frames together, as the real validation protocol scores them.
TEST_F(Jobs, AnEvalJobScoresSeveralTreesAsOneSet) {
  const std::string kitti = testing::kitti_dir(), extra = testing::shared_dir() + "/kitti_extra";
  if (!fs::exists(kitti + "/ImageSets/val.txt") || !fs::exists(extra + "/ImageSets/all.txt"))
    GTEST_SKIP() << "../shared/kitti or ../shared/kitti_extra is absent";
  auto server = start(state_.file("state"), {"--data-root", kitti, "--data-root", extra});
  auto c = server->client();
  const json trees = {{{"root", kitti}, {"split", "val"}}, {{"root", extra}, {"split", "all"}}};
  const json ev = finished_car_eval(c, trees);
  ASSERT_EQ(ev["state"], "succeeded") << ev.dump(2);
  ASSERT_EQ(ev["steps"].size(), 3u) << ev["steps"].dump(2);
  EXPECT_EQ(ev["steps"][0]["name"], "detect");
  EXPECT_EQ(ev["steps"][1]["name"], "detect");
  const std::string eval_command = ev["steps"][2]["command"];
  EXPECT_NE(eval_command.find("--gt " + fs::canonical(kitti).string() + "/training/label_2"), std::string::npos);
  EXPECT_NE(eval_command.find("--gt " + fs::canonical(extra).string() + "/training/label_2"), std::string::npos);
  EXPECT_EQ(ev["report"]["frames"], 18);                               // 9 + 9
  EXPECT_EQ(ev["report"]["strict"]["Car"]["num_gt"]["moderate"], 34);  // the real-val protocol's 34 moderate cars
  // 13 easy cars: the devkit's sampling caps any detector's easy AP40 at 30 there, and the report says so.
  EXPECT_DOUBLE_EQ(ev["report"]["strict"]["Car"]["ceiling"]["easy"]["AP40"].get<double>(), 30.0);
  EXPECT_DOUBLE_EQ(ev["report"]["strict"]["Car"]["ceiling"]["hard"]["AP40"].get<double>(), 100.0);
  EXPECT_TRUE(ev["request"]["data"].is_array());
  // Each tree's results have a directory of their own, paired with its labels.
  for (const char* dir : {"/results/1 ", "/results/2"})
    EXPECT_NE(eval_command.find(dir), std::string::npos) << dir << " in " << eval_command;
  // The same frame of the same tree twice would count twice: refused.
  auto post = [&](const json& body) { return c.Post("/v1/jobs", kAuth, body.dump(), "application/json"); };
  auto twice = post({{"kind", "eval"}, {"data", {trees[0], trees[0]}}});
  ASSERT_EQ(twice->status, 422) << twice->body;
  EXPECT_NE(twice->body.find("scored twice"), std::string::npos) << twice->body;
  auto empty = post({{"kind", "eval"}, {"data", json::array()}});
  ASSERT_EQ(empty->status, 400) << empty->body;
}

// Trees number their frames from 000000: kitti's val frames and drive 0005's scans share ids and still score as one
// set (the real-scan card's 98 moderate cars: real-val and drive 0005 together).
TEST_F(Jobs, AnEvalJobScoresTreesWhoseFrameIdsCollide) {
  const std::string kitti = testing::kitti_dir(), drive = testing::shared_dir() + "/kitti_drive0005";
  if (!fs::exists(kitti + "/ImageSets/val.txt") || !fs::exists(drive + "/ImageSets/all.txt"))
    GTEST_SKIP() << "../shared/kitti or ../shared/kitti_drive0005 is absent";
  auto server = start(state_.file("state"), {"--data-root", kitti, "--data-root", drive});
  auto c = server->client();
  const json trees = {{{"root", kitti}, {"split", "val"}}, {{"root", drive}, {"split", "all"}}};
  const json ev = finished_car_eval(c, trees);
  ASSERT_EQ(ev["state"], "succeeded") << ev.dump(2);
  EXPECT_EQ(ev["report"]["frames"], 71);                                    // 9 + 62
  EXPECT_EQ(ev["report"]["strict"]["Car"]["num_gt"]["moderate"], 11 + 64);  // both trees' moderate cars
  EXPECT_TRUE(ev["report"]["frames_without_results"].empty()) << ev["report"]["frames_without_results"];
  // Per-frame figures name each frame by its tree's position in the request.
  const json& frames = ev["report"]["per_frame_iou"]["frames"];
  ASSERT_FALSE(frames.empty());
  bool first = false, second = false;
  for (const json& f : frames) {
    const std::string fid = f["id"];
    first = first || fid.rfind("1/", 0) == 0;
    second = second || fid.rfind("2/", 0) == 0;
  }
  EXPECT_TRUE(first && second) << frames.dump();
  // A SynthKITTI set (its frames numbered from 000000 too) scores beside a real tree.
  const json mx = finished_car_eval(c, {trees[0], {{"synthkitti", {{"frames", 8}, {"seed", 3}}}}});
  ASSERT_EQ(mx["state"], "succeeded") << mx.dump(2);
  EXPECT_GT(mx["report"]["frames"].get<int>(), 9) << mx["report"].dump();
  EXPECT_GT(mx["report"]["strict"]["Car"]["num_gt"]["moderate"].get<int>(), 11);
}

// A fine-tuning job with bank pasting and a teacher to distil is stored normalised and runs `voxeld train --bank
// ... --init ... --teacher ...`.
TEST_F(Jobs, AFineTuningJobWithABankOfRealObjectsAndATeacherRunsTrainWithThem) {
  VOXELD_REQUIRE_KITTI();
  const std::string kitti = fs::canonical(testing::kitti_dir()).string();
  auto server =
      start(state_.file("state"), {"--data-root", kitti, "--data-root", fs::path(kModel).parent_path().string()});
  auto c = server->client();
  const json body = {{"kind", "train"},
                     {"data", {{{"root", kitti}, {"split", "val"}}}},
                     {"bank", {{{"root", kitti}}}},
                     {"init", {{"path", fs::canonical(kModel).string()}}},
                     {"teacher", {{"path", fs::canonical(kModel).string()}}},
                     {"config", "cpu_default"},
                     {"set", {{"aug_bank_objects", 3}, {"distill_alpha", 0.5}}},
                     {"epochs", 1},
                     {"max_frames", 2}};
  auto r = c.Post("/v1/jobs", kAuth, body.dump(), "application/json");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 201) << r->body;
  const long id = json::parse(r->body)["id"].get<long>();
  const json done = wait_for(
      c, id, [](const json& j) { return state_is(j, "succeeded") || state_is(j, "failed"); }, 240);
  ASSERT_EQ(done["state"], "succeeded") << done.dump();
  EXPECT_EQ(done["request"]["bank"][0]["root"], kitti);
  EXPECT_EQ(done["request"]["bank"][0]["split"], "train");
  EXPECT_EQ(done["request"]["init"], fs::canonical(kModel).string());
  auto log = c.Get("/v1/jobs/" + std::to_string(id) + "/log", kAuth);
  ASSERT_TRUE(log);
  EXPECT_NE(log->body.find("--bank " + kitti + ":train"), std::string::npos) << log->body;
  EXPECT_NE(log->body.find("initialised from"), std::string::npos) << log->body;
  EXPECT_NE(log->body.find("object bank: "), std::string::npos) << log->body;
  EXPECT_EQ(done["request"]["teacher"], fs::canonical(kModel).string());
  EXPECT_NE(log->body.find("distilling from " + fs::canonical(kModel).string() + ": 1 model(s), alpha 0.5"),
            std::string::npos)
      << log->body;
}

}  // namespace
}  // namespace voxeld
