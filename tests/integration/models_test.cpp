// Several models in one real server on loopback: each answers by its name with its own classes, a third is loaded
// while eight clients keep detecting on the first two (no request fails), an unknown name is a 404 naming the
// models there, a damaged checkpoint under a name is a 422 that leaves the loaded ones serving, models unload, and
// /metrics counts detections by model.
#include <gtest/gtest.h>
#include <httplib.h>

#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "common/text.h"
#include "support/api_expect.h"
#include "support/server_process.h"
#include "support/test_support.h"

using nlohmann::json;
namespace fs = std::filesystem;

namespace voxeld {
namespace {

const std::string kZoo = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/";
const std::string kCarModel = kZoo + "cpu_real_roi.ckpt";
const std::string kThreeClassModel = kZoo + "cpu_three_class_roi.ckpt";
const std::string kKey = "models-key";
const httplib::Headers kAuth = {{"Authorization", "Bearer " + kKey}};

using testing::expect_error;

std::set<std::string> labels_of(const json& answer) {
  std::set<std::string> labels;
  for (const json& d : answer["detections"]) labels.insert(d["label"].get<std::string>());
  return labels;
}

// One server for the suite: the car model as "car" (the default) and the three-class model as "three"; a model
// directory with a third checkpoint and a damaged one; a SynthKITTI frame with people in it.
class Models : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (!fs::exists(kCarModel) || !fs::exists(kThreeClassModel)) return;
    dir_ = std::make_unique<testing::TempDir>();
    fs::create_directories(dir_->file("models"));
    fs::copy_file(kZoo + "cpu_default.ckpt", dir_->file("models/cpu_default.ckpt"));
    testing::write_text(dir_->file("models/broken.ckpt"), "not a checkpoint");
    const std::string simulate = std::string(VOXELD_BINARY) + " simulate --no-images --frames 6 --seed 41 --out " +
                                 dir_->file("synth") + " > /dev/null 2>&1";
    ASSERT_EQ(std::system(simulate.c_str()), 0);
    // The frame with the most pedestrians and cyclists.
    size_t most = 0;
    for (int i = 0; i < 6; ++i) {
      char id[8];
      std::snprintf(id, sizeof(id), "%06d", i);
      const std::string labels = text::read_file(dir_->file("synth/training/label_2/") + id + ".txt");
      size_t people = 0;
      for (std::string_view line : text::split_lines(labels))
        people += line.rfind("Pedestrian", 0) == 0 || line.rfind("Cyclist", 0) == 0;
      if (people >= most) most = people, frame_ = dir_->file("synth/training/velodyne/") + id + ".bin";
    }
    server_ = std::make_unique<testing::ServerProcess>(std::vector<std::string>{
        "--model", "car=" + kCarModel, "--model", "three=" + kThreeClassModel, "--model-dir", dir_->file("models"),
        "--data-root", dir_->file("synth"), "--api-key", kKey, "--queue", "32", "--state-dir", dir_->file("state")});
  }
  static void TearDownTestSuite() {
    server_.reset();  // stopped before its directory goes
    dir_.reset();
  }
  void SetUp() override {
    if (server_ == nullptr) GTEST_SKIP() << "no " << kCarModel << " or " << kThreeClassModel;
  }
  static httplib::Client client() { return server_->client(); }
  static httplib::Result detect(httplib::Client& c, const std::string& model, const std::string& extra = "") {
    std::string query = model.empty() ? "" : "?model=" + model;
    if (!extra.empty()) query += (query.empty() ? "?" : "&") + extra;
    return c.Post("/v1/detect" + query, text::read_file(frame_), "application/octet-stream");
  }
  static inline std::unique_ptr<testing::TempDir> dir_;
  static inline std::unique_ptr<testing::ServerProcess> server_;
  static inline std::string frame_;
};

TEST_F(Models, ListsTheServedModelsWithTheirClassesConfigAndMemory) {
  auto c = client();
  auto r = c.Get("/v1/models");
  ASSERT_EQ(r->status, 200) << r->body;
  const json list = json::parse(r->body);
  EXPECT_EQ(list["default"], "car");
  std::map<std::string, json> by_name;
  for (const json& m : list["models"]) by_name[m["name"]] = m;
  ASSERT_TRUE(by_name.count("car") && by_name.count("three")) << r->body;
  EXPECT_EQ(by_name["car"]["classes"], json({"Car"}));
  EXPECT_EQ(by_name["three"]["classes"], json({"Car", "Pedestrian", "Cyclist"}));
  EXPECT_TRUE(by_name["car"]["default"].get<bool>());
  EXPECT_FALSE(by_name["three"]["default"].get<bool>());
  EXPECT_EQ(by_name["three"]["config_name"], "cpu_three_class_roi");
  for (const auto& [name, m] : by_name) {
    EXPECT_GT(m["parameters"].get<long>(), 100000) << name;
    EXPECT_EQ(m["ensemble_size"], 1) << name;
    EXPECT_EQ(m["weight_bytes"].get<long>(), 4 * m["parameters"].get<long>()) << name;
    EXPECT_NE(m["config"].get<std::string>().find("classes = "), std::string::npos) << name;
  }
  // The model directory's checkpoints are listed as loadable, not served.
  std::set<std::string> available;
  for (const json& a : list["available"]) available.insert(a["name"].get<std::string>());
  EXPECT_EQ(available, (std::set<std::string>{"broken.ckpt", "cpu_default.ckpt"}));
  r = c.Get("/v1/models/three");
  ASSERT_EQ(r->status, 200);
  EXPECT_EQ(json::parse(r->body)["path"], kThreeClassModel);
  EXPECT_EQ(json::parse(c.Get("/v1/models/current")->body)["name"], "car");
  EXPECT_EQ(json::parse(c.Get("/ready")->body)["models"], json({"car", "three"}));
}

TEST_F(Models, EachAnswersByItsNameWithItsOwnClasses) {
  auto c = client();
  auto r = detect(c, "three");
  ASSERT_EQ(r->status, 200) << r->body;
  const json three = json::parse(r->body);
  EXPECT_EQ(three["model_name"], "three");
  EXPECT_EQ(r->get_header_value("X-Voxeld-Model-Name"), "three");
  const std::set<std::string> people = labels_of(three);
  for (const std::string& l : people) EXPECT_TRUE(l == "Car" || l == "Pedestrian" || l == "Cyclist") << l;
  EXPECT_TRUE(people.count("Pedestrian") || people.count("Cyclist")) << "no person found on " << frame_;
  // The default model without a name, by its name, and named in a JSON body.
  r = detect(c, "");
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["model_name"], "car");
  EXPECT_EQ(labels_of(json::parse(r->body)), std::set<std::string>{"Car"});
  r = c.Post("/v1/detect", json{{"path", frame_}, {"model", "three"}, {"classes", {"Pedestrian"}}}.dump(),
             "application/json");
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["model_name"], "three");
  const std::set<std::string> only = labels_of(json::parse(r->body));
  EXPECT_TRUE(only.empty() || only == std::set<std::string>{"Pedestrian"});
  // A class the named model does not detect.
  expect_error(detect(c, "car", "classes=Pedestrian"), 422, "model 'car' detects (Car)");
}

TEST_F(Models, AnUnknownNameIsA404NamingTheModelsThere) {
  auto c = client();
  expect_error(detect(c, "nope"), 404, "no model 'nope' is loaded (loaded: car, three)");
  expect_error(c.Get("/v1/models/nope"), 404, "loaded: car, three");
  expect_error(c.Delete("/v1/models/nope", kAuth), 404, "loaded: car, three");
  expect_error(c.Post("/v1/detect", json{{"path", frame_}, {"model", "nope"}}.dump(), "application/json"), 404,
               "no model 'nope'");
  // Eval jobs name served models the same way.
  expect_error(
      c.Post("/v1/jobs", kAuth,
             json{{"kind", "eval"}, {"model", {{"served", "nope"}}}, {"data", {{"root", dir_->file("synth")}}}}.dump(),
             "application/json"),
      404, "loaded: car, three");
}

TEST_F(Models, ADamagedCheckpointUnderANameIsA422AndTheLoadedOnesKeepServing) {
  auto c = client();
  const std::string before = json::parse(c.Get("/v1/models/car")->body)["checksum"];
  expect_error(
      c.Post("/v1/models/load", kAuth, json{{"name", "broken.ckpt"}, {"model", "car"}}.dump(), "application/json"), 422,
      "broken.ckpt");
  expect_error(
      c.Post("/v1/models/load", kAuth, json{{"name", "broken.ckpt"}, {"model", "fresh"}}.dump(), "application/json"),
      422, "not a voxeld checkpoint");
  expect_error(c.Post("/v1/models/load", kAuth, json{{"name", "cpu_default.ckpt"}, {"model", "no/slash"}}.dump(),
                      "application/json"),
               400, "model name 'no/slash'");
  EXPECT_EQ(json::parse(c.Get("/v1/models/car")->body)["checksum"], before);
  EXPECT_EQ(json::parse(c.Get("/v1/models")->body)["models"].size(), 2u);  // "fresh" never appeared
  for (const std::string model : {"car", "three"}) {
    auto r = detect(c, model);
    ASSERT_EQ(r->status, 200) << r->body;
    EXPECT_EQ(json::parse(r->body)["model_name"], model);
  }
}

TEST_F(Models, AThirdLoadsWhileEightClientsKeepDetectingOnTheFirstTwo) {
  std::atomic<bool> stop{false};
  std::atomic<int> answered{0}, failed{0};
  std::vector<std::string> failures(8);
  std::vector<std::thread> clients;
  for (int i = 0; i < 8; ++i) {
    clients.emplace_back([&, i] {
      auto c = client();
      const std::string model = i % 2 ? "three" : "car";
      while (!stop) {
        auto r = detect(c, model);
        if (r && r->status == 200 && json::parse(r->body)["model_name"] == model) {
          ++answered;
        } else {
          ++failed;
          failures[static_cast<size_t>(i)] = r ? r->body : "no response";
        }
      }
    });
  }
  while (answered < 8) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  auto c = client();
  auto r = c.Post("/v1/models/load", kAuth, json{{"name", "cpu_default.ckpt"}, {"model", "third"}}.dump(),
                  "application/json");
  const int during = answered;
  // The clients go on for a few passes after the load, then the third answers by its name too.
  while (answered < during + 16) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  stop = true;
  for (auto& t : clients) t.join();
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["name"], "third");
  EXPECT_FALSE(json::parse(r->body)["default"].get<bool>());
  EXPECT_EQ(failed, 0) << [&] {
    std::string all;
    for (const auto& f : failures) all += f + "\n";
    return all;
  }();
  auto third = detect(c, "third");
  ASSERT_EQ(third->status, 200) << third->body;
  EXPECT_EQ(json::parse(third->body)["model_name"], "third");
  // Detections counted by model.
  const std::string metrics = c.Get("/metrics")->body;
  for (const std::string model : {"car", "three", "third"}) {
    EXPECT_NE(metrics.find("voxeld_model_detect_seconds_count{model=\"" + model + "\"}"), std::string::npos) << model;
    EXPECT_NE(metrics.find("voxeld_model_info{model=\"" + model + "\""), std::string::npos) << model;
  }
  // Unloaded: gone from the list, the metrics' info and detection; the others serve on.
  r = c.Delete("/v1/models/third", kAuth);
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["default"], "car");
  expect_error(detect(c, "third"), 404, "loaded: car, three");
  EXPECT_EQ(c.Get("/metrics")->body.find("voxeld_model_info{model=\"third\""), std::string::npos);
  EXPECT_EQ(detect(c, "three")->status, 200);
  expect_error(c.Delete("/v1/models/car"), 401, "Authorization");
}

// Without --model, every checkpoint of --model-dir is served, named by its stem; the default passes on when the
// default is unloaded, and the last model cannot be unloaded. Bad start options fail before the server listens.
TEST(ModelsLifecycle, AModelDirectoryIsServedWholeAndTheLastModelStays) {
  if (!fs::exists(kZoo + "cpu_default.ckpt")) GTEST_SKIP() << "no " << kZoo << "cpu_default.ckpt";
  testing::TempDir dir;
  fs::create_directories(dir.file("models"));
  fs::copy_file(kZoo + "cpu_default.ckpt", dir.file("models/b_model.ckpt"));
  fs::copy_file(kZoo + "cpu_default.ckpt", dir.file("models/a_model.ckpt"));
  testing::ServerProcess server(
      {"--model-dir", dir.file("models"), "--default-model", "b_model", "--state-dir", dir.file("state")});
  auto c = server.client();
  json list = json::parse(c.Get("/v1/models")->body);
  ASSERT_EQ(list["models"].size(), 2u) << list.dump();
  EXPECT_EQ(list["models"][0]["name"], "a_model");
  EXPECT_EQ(list["default"], "b_model");
  auto r = c.Delete("/v1/models/b_model");
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["default"], "a_model");
  expect_error(c.Delete("/v1/models/a_model"), 409, "the only model loaded");
  r = c.Post("/v1/detect", std::string(16 * 200, '\0'), "application/octet-stream");
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["model_name"], "a_model");
  // A load without a name replaces the default model under its name.
  r = c.Post("/v1/models/load", json{{"name", "b_model.ckpt"}}.dump(), "application/json");
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["name"], "a_model");
  EXPECT_EQ(json::parse(r->body)["path"], fs::absolute(dir.file("models/b_model.ckpt")).lexically_normal().string());

  const std::string voxeld = VOXELD_BINARY;
  auto start_fails = [&](const std::string& args, const std::string& fragment) {
    const std::string out = dir.file("out.txt");
    const int rc = std::system((voxeld + " serve --port 0 " + args + " > " + out + " 2>&1").c_str());
    EXPECT_TRUE(WIFEXITED(rc) && WEXITSTATUS(rc) != 0) << args;
    const std::string said = text::read_file(out);
    EXPECT_NE(said.find(fragment), std::string::npos) << said;
  };
  start_fails("--model x=" + dir.file("models/a_model.ckpt") + " --model x=" + dir.file("models/b_model.ckpt"),
              "two models named 'x'");
  start_fails("--model " + dir.file("models/a_model.ckpt") + " --default-model other",
              "--default-model 'other' is none of the models served");
  start_fails("--model 'bad name=" + dir.file("models/a_model.ckpt") + "'", "model name 'bad name'");
  start_fails("--model current=" + dir.file("models/a_model.ckpt"), "reserved");
}

// An ensemble checkpoint (voxeld export --model A --model B) is served as one model: its info says so and counts
// both networks' parameters, and it answers detections by its name.
TEST(ModelsLifecycle, AnEnsembleCheckpointIsServedAsOneModel) {
  if (!fs::exists(kZoo + "cpu_default.ckpt")) GTEST_SKIP() << "no " << kZoo << "cpu_default.ckpt";
  testing::TempDir dir;
  const std::string single = kZoo + "cpu_default.ckpt", pair = dir.file("pair.ckpt");
  const std::string command = std::string(VOXELD_BINARY) + " export --model " + single + " --model " + single +
                              " --out " + pair + " > /dev/null 2>&1";
  ASSERT_EQ(std::system(command.c_str()), 0);
  const std::string simulate = std::string(VOXELD_BINARY) + " simulate --no-images --frames 1 --seed 41 --out " +
                               dir.file("synth") + " > /dev/null 2>&1";
  ASSERT_EQ(std::system(simulate.c_str()), 0);
  testing::ServerProcess server(
      {"--model", "one=" + single, "--model", "pair=" + pair, "--state-dir", dir.file("state")});
  auto c = server.client();
  const json one = json::parse(c.Get("/v1/models/one")->body), both = json::parse(c.Get("/v1/models/pair")->body);
  EXPECT_EQ(one["ensemble_size"], 1);
  EXPECT_EQ(both["ensemble_size"], 2) << both.dump();
  EXPECT_EQ(both["parameters"].get<long>(), 2 * one["parameters"].get<long>());
  EXPECT_EQ(both["config_name"], one["config_name"]);
  const std::string cloud = text::read_file(dir.file("synth/training/velodyne/000000.bin"));
  auto r = c.Post("/v1/detect?model=pair", cloud, "application/octet-stream");
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["model_name"], "pair");
  // A model beside itself finds what it finds alone.
  const json alone = json::parse(c.Post("/v1/detect?model=one", cloud, "application/octet-stream")->body);
  EXPECT_EQ(json::parse(r->body)["detections"].size(), alone["detections"].size());
  EXPECT_FALSE(alone["detections"].empty());
}

}  // namespace
}  // namespace voxeld
