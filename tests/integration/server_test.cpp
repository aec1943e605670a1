// The real voxeld server on loopback, driven over HTTP: readiness, detection in every body form, every error
// status this milestone's routes can give, auth, metrics, and the contract document.
#include <gtest/gtest.h>
#include <httplib.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <thread>

#include "common/text.h"
#include "support/api_expect.h"
#include "support/raw_connection.h"
#include "support/server_process.h"
#include "support/test_support.h"

using nlohmann::json;

namespace voxeld {
namespace {

const std::string kModel = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt";
const std::string kKey = "test-key-123";

// The suite's server: the committed model, a key, small limits; job records in a private state directory.
class ServerProcess : public testing::ServerProcess {
 public:
  explicit ServerProcess(const std::vector<std::string>& extra) : testing::ServerProcess(args(extra)) {}

 private:
  static std::vector<std::string> args(const std::vector<std::string>& extra) {
    static testing::TempDir state;
    std::vector<std::string> a = {"--model",      kModel,   "--api-key", kKey, "--max-body-mb", "8",
                                  "--max-points", "400000", "--queue",   "4",  "--state-dir",   state.file("state")};
    a.insert(a.end(), extra.begin(), extra.end());
    return a;
  }
};

using testing::expect_error;

class Server : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (!std::filesystem::exists(kModel)) return;
    root_ = new testing::TempDir();
    std::filesystem::create_directories(root_->file("data"));
    std::vector<std::string> extra = {"--data-root", root_->file("data"), "--model-dir",
                                      std::string(VOXELD_SOURCE_DIR) + "/model/zoo"};
    if (testing::has_kitti()) extra.insert(extra.end(), {"--data-root", testing::kitti_dir()});
    server_ = new ServerProcess(extra);
  }
  static void TearDownTestSuite() {
    delete server_;
    delete root_;
    server_ = nullptr;
    root_ = nullptr;
  }
  void SetUp() override {
    if (server_ == nullptr) GTEST_SKIP() << "no model at " << kModel;
  }
  // The support client's long read timeout: under load (ctest -j2 beside a training run) a first fov=full request,
  // which builds the sector detector, took longer than httplib's default 5 s, and a null result crashed the test.
  httplib::Client client() const { return server_->client(); }
  static ServerProcess* server_;
  static testing::TempDir* root_;
};

ServerProcess* Server::server_ = nullptr;
testing::TempDir* Server::root_ = nullptr;

TEST_F(Server, HealthReadyModelAndContract) {
  auto c = client();
  auto r = c.Get("/health");
  ASSERT_TRUE(r);
  EXPECT_EQ(json::parse(r->body)["status"], "ok");
  r = c.Get("/v1/models/current");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200);
  const json m = json::parse(r->body);
  EXPECT_EQ(m["config_name"], "cpu_default");
  EXPECT_EQ(m["classes"][0], "Car");
  // The card's figures beside the committed checkpoint (model/zoo/cpu_default.metrics).
  EXPECT_DOUBLE_EQ(m["metrics"]["car_3d_ap40_moderate"].get<double>(), 65.65) << m["metrics"].dump();
  EXPECT_EQ(m["metrics"]["synth_eval_seed"], 77);
  r = c.Get("/v1/models");
  ASSERT_EQ(r->status, 200);
  EXPECT_GE(json::parse(r->body)["models"].size(), 1u);
  r = c.Get("/openapi.yaml");
  ASSERT_EQ(r->status, 200);
  EXPECT_EQ(r->body, text::read_file(std::string(VOXELD_SOURCE_DIR) + "/openapi/openapi.yaml"));
}

TEST_F(Server, DetectsARealFrameInEveryBodyForm) {
  VOXELD_REQUIRE_KITTI();
  auto c = client();
  const std::string t = testing::kitti_dir() + "/training/";
  const std::string bin = text::read_file(t + "velodyne/000008.bin");
  auto r = c.Post("/v1/detect?calib_path=" + t + "calib/000008.txt", bin, "application/octet-stream");
  ASSERT_TRUE(r);
  ASSERT_EQ(r->status, 200) << r->body;
  const json a = json::parse(r->body);
  EXPECT_EQ(a["num_points"], static_cast<long>(bin.size() / 16));
  ASSERT_TRUE(a["detections"].is_array());
  for (const json& d : a["detections"]) {
    EXPECT_EQ(d["box"].size(), 7u);
    EXPECT_TRUE(d.contains("camera_box"));
  }
  EXPECT_GT(a["timings_ms"]["total"].get<double>(), 0);

  r = c.Post("/v1/detect", json{{"path", t + "velodyne/000008.bin"}, {"calib_path", t + "calib/000008.txt"}}.dump(),
             "application/json");
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["detections"], a["detections"]);  // the same model on the same cloud

  httplib::MultipartFormDataItems parts = {
      {"cloud", bin, "000008.bin", "application/octet-stream"},
      {"calib", text::read_file(t + "calib/000008.txt"), "000008.txt", "text/plain"}};
  r = c.Post("/v1/detect", parts);
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["detections"], a["detections"]);

  r = c.Post("/v1/detect?format=kitti&calib_path=" + t + "calib/000008.txt", bin, "application/octet-stream");
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(r->get_header_value("Content-Type"), "text/plain");

  // The served model has one stage: first_stage_only gives the same boxes, and no RoI head time either way.
  r = c.Post("/v1/detect?first_stage_only=true&calib_path=" + t + "calib/000008.txt", bin, "application/octet-stream");
  ASSERT_EQ(r->status, 200) << r->body;
  const json first = json::parse(r->body);
  EXPECT_EQ(first["detections"], a["detections"]);
  EXPECT_EQ(first["timings_ms"]["roi_head"], 0.0);
  EXPECT_EQ(a["timings_ms"]["roi_head"], 0.0);
}

// fov=full (issue 30): the scan turned half round puts the cars ahead behind the sensor; fov=full finds them there,
// fov=front does not look. With a calibration only the boxes in the camera's view carry camera fields.
TEST_F(Server, FullFieldOfViewFindsTheCarsBehind) {
  VOXELD_REQUIRE_KITTI();
  auto c = client();
  const std::string t = testing::kitti_dir() + "/training/";
  std::string bin = text::read_file(t + "velodyne/000008.bin");
  std::string turned = bin;  // x, y -> -x, -y: a half turn about z
  for (size_t i = 0; i + 16 <= turned.size(); i += 16) {
    for (size_t k = 0; k < 2; ++k) {
      float v;
      std::memcpy(&v, turned.data() + i + 4 * k, 4);
      v = -v;
      std::memcpy(turned.data() + i + 4 * k, &v, 4);
    }
  }
  auto r = c.Post("/v1/detect", bin, "application/octet-stream");
  ASSERT_EQ(r->status, 200) << r->body;
  const json front = json::parse(r->body);
  EXPECT_EQ(front["fov"], "front");
  r = c.Post("/v1/detect?fov=full", turned, "application/octet-stream");
  ASSERT_EQ(r->status, 200) << r->body;
  const json full = json::parse(r->body);
  EXPECT_EQ(full["fov"], "full");
  EXPECT_EQ(full["num_points"], static_cast<long>(bin.size() / 16));
  r = c.Post("/v1/detect", turned, "application/octet-stream");
  ASSERT_EQ(r->status, 200) << r->body;
  const json front_of_turned = json::parse(r->body);
  int ahead = 0, found_behind = 0;
  for (const json& f : front["detections"]) {
    const double x = f["box"][0], y = f["box"][1];
    if (f["score"].get<double>() < 0.5 || !(std::abs(y) < x - 2)) continue;
    ++ahead;
    for (const json& d : full["detections"]) {
      if (std::hypot(d["box"][0].get<double>() + x, d["box"][1].get<double>() + y) <= 0.3) {
        ++found_behind;
        break;
      }
    }
  }
  ASSERT_GE(ahead, 3) << front.dump();
  EXPECT_GE(found_behind, ahead - 1) << full.dump();
  for (const json& d : front_of_turned["detections"]) EXPECT_GE(d["box"][0].get<double>(), 0);  // front looks ahead
  EXPECT_GT(full["timings_ms"]["total"].get<double>(), 0);

  // A calibration with fov=full: nothing cropped; camera fields exactly for the boxes in view, and a note saying so.
  r = c.Post("/v1/detect",
             json{{"path", t + "velodyne/000008.bin"}, {"calib_path", t + "calib/000008.txt"}, {"fov", "full"}}.dump(),
             "application/json");
  ASSERT_EQ(r->status, 200) << r->body;
  const json with_calib = json::parse(r->body);
  int in_view = 0, out_of_view = 0;
  for (const json& d : with_calib["detections"]) {
    const bool seen = d.at("in_camera_view").get<bool>();
    (seen ? in_view : out_of_view)++;
    EXPECT_EQ(d.contains("camera_box"), seen) << d.dump();
    EXPECT_EQ(d.contains("bbox"), seen) << d.dump();
  }
  EXPECT_GT(in_view, 0);
  EXPECT_GT(out_of_view, 0);
  EXPECT_NE(with_calib.at("camera_view_note").get<std::string>().find(std::to_string(in_view) + " of "),
            std::string::npos)
      << with_calib["camera_view_note"];
  r = c.Post("/v1/detect?fov=full&format=kitti&calib_path=" + t + "calib/000008.txt", bin, "application/octet-stream");
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(static_cast<int>(std::count(r->body.begin(), r->body.end(), '\n')), in_view);  // the camera's view only
  r = c.Post("/v1/detect?fov=full&format=png", turned, "application/octet-stream");
  ASSERT_EQ(r->status, 200);
  EXPECT_EQ(r->get_header_value("Content-Type"), "image/png");

  r = c.Get("/v1/models/current");
  ASSERT_EQ(r->status, 200);
  const json m = json::parse(r->body);
  EXPECT_EQ(m["surround"]["sectors"], 4);
  EXPECT_DOUBLE_EQ(m["surround"]["full_radius_m"].get<double>(), 51.2);

  expect_error(c.Post("/v1/detect?fov=sideways", bin, "application/octet-stream"), 400,
               "fov must be front or full, got 'sideways'");
  expect_error(c.Post("/v1/detect", json{{"path", t + "velodyne/000008.bin"}, {"fov", 360}}.dump(), "application/json"),
               400, "fov");
}

// test_time_flip: the cloud and its mirror image in one batch, boxes fused; the clear cars stay where they were.
TEST_F(Server, TestTimeFlipKeepsTheClearCars) {
  VOXELD_REQUIRE_KITTI();
  auto c = client();
  const std::string bin = text::read_file(testing::kitti_dir() + "/training/velodyne/000008.bin");
  auto r = c.Post("/v1/detect", bin, "application/octet-stream");
  ASSERT_EQ(r->status, 200) << r->body;
  const json plain = json::parse(r->body);
  r = c.Post("/v1/detect?test_time_flip=true", bin, "application/octet-stream");
  ASSERT_EQ(r->status, 200) << r->body;
  const json flipped = json::parse(r->body);
  int clear = 0, kept = 0;
  for (const json& p : plain["detections"]) {
    if (p["score"].get<double>() < 0.8) continue;
    ++clear;
    for (const json& f : flipped["detections"]) {
      if (std::hypot(f["box"][0].get<double>() - p["box"][0].get<double>(),
                     f["box"][1].get<double>() - p["box"][1].get<double>()) < 0.3) {
        ++kept;
        break;
      }
    }
  }
  ASSERT_GT(clear, 0);
  EXPECT_EQ(kept, clear) << flipped.dump();
  for (const json& f : flipped["detections"]) EXPECT_GE(f["score"].get<double>(), 0.3);  // the model's threshold
  expect_error(c.Post("/v1/detect?test_time_flip=maybe", bin, "application/octet-stream"), 400,
               "test_time_flip must be true or false, got 'maybe'");
}

TEST_F(Server, BadUploadsAreJsonErrors) {
  auto c = client();
  expect_error(c.Post("/v1/detect", "", "application/octet-stream"), 400, "empty body");
  expect_error(c.Post("/v1/detect", std::string(17, 'x'), "application/octet-stream"), 400, "not a multiple of 16");
  std::string nan_cloud(32, '\0');
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::memcpy(nan_cloud.data() + 4, &nan, 4);
  expect_error(c.Post("/v1/detect", nan_cloud, "application/octet-stream"), 400, "NaN at point 0");
  expect_error(c.Post("/v1/detect", "<xml/>", "text/xml"), 415, "Content-Type");
  expect_error(c.Post("/v1/detect", "{not json", "application/json"), 400, "not valid JSON");
  expect_error(c.Post("/v1/detect", json{{"file", "x"}}.dump(), "application/json"), 400, "missing field 'path'");
  expect_error(c.Post("/v1/detect?first_stage_only=maybe", std::string(32, '\0'), "application/octet-stream"), 400,
               "first_stage_only must be true or false");
  // 500,000 points: under the body limit, over the point cap.
  expect_error(c.Post("/v1/detect", std::string(500000 * 16, '\0'), "application/octet-stream"), 413, "over the limit");
  // Over the 8 MB body limit.
  auto big = c.Post("/v1/detect", std::string(9 << 20, '\0'), "application/octet-stream");
  ASSERT_TRUE(big);
  EXPECT_EQ(big->status, 413);
  expect_error(c.Get("/v1/nothing"), 404, "no route GET /v1/nothing");
}

// Input that is not UTF-8, or huge, is echoed escaped and cut in a 4xx, never a 500; ids past a long are 404s.
TEST_F(Server, HostileInputGetsCleanErrors) {
  auto c = client();
  auto clean = [](const httplib::Result& r, int status) {
    ASSERT_TRUE(r) << "no response";
    EXPECT_EQ(r->status, status) << r->body;
    const json body = json::parse(r->body, nullptr, false);  // valid JSON, so valid UTF-8
    ASSERT_TRUE(body.is_object() && body.contains("error")) << r->body;
    EXPECT_LT(r->body.size(), 4096u);
  };
  clean(c.Post("/v1/detect", "{\"path\": \"\xff\xfe\"}", "application/json"), 400);
  clean(c.Post("/v1/detect", std::string("\xff\xfe{}"), "application/json"), 400);
  httplib::MultipartFormDataItems parts = {{"cloud", std::string(32, '\0'), "a.bin", "application/octet-stream"},
                                           {"calib", "P0: \xff\xfe\xfd garbage\n", "c.txt", "text/plain"}};
  clean(c.Post("/v1/detect", parts), 400);
  clean(c.Post("/v1/detect", json{{"path", "/" + std::string(1 << 20, 'a')}}.dump(), "application/json"), 403);
  // A 100-byte PLY claiming 10^11 vertices: a quick 400, nothing allocated; a PCD over --max-points: 413 unread.
  testing::write_text(root_->file("data/huge.ply"),
                      "ply\nformat binary_little_endian 1.0\nelement vertex 100000000000\nproperty float x\n"
                      "property float y\nproperty float z\nend_header\n");
  // (The message is the header check's: PCL's reader, which allocated first, never says "claims".)
  expect_error(c.Post("/v1/detect", json{{"path", root_->file("data/huge.ply")}}.dump(), "application/json"), 400,
               "claims 100000000000 points");
  std::string pcd =
      "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 500000\nHEIGHT 1\n"
      "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 500000\nDATA binary\n";
  pcd.append(500000 * 12, '\0');
  expect_error(c.Post("/v1/points?cloud_format=pcd", pcd, "application/octet-stream"), 413,
               "500000 points, over the limit of 400000");
  // A form body is bytes of the wrong type (the route reads bodies itself; httplib's 8 KB form parse never runs).
  expect_error(c.Post("/v1/detect", std::string(1 << 20, 'a'), "application/x-www-form-urlencoded"), 415,
               "Content-Type 'application/x-www-form-urlencoded'");
  const std::string huge = "/v1/jobs/99999999999999999999999";
  for (const std::string& p : {huge, huge + "/log", huge + "/artifacts", huge + "/events"})
    expect_error(c.Get(p), 404, "no job 99999999999999999999999");
  httplib::Headers auth = {{"Authorization", std::string("Bearer ") + kKey}};
  expect_error(c.Delete(huge, auth), 404, "no job");
  expect_error(c.Post(huge + "/resume", auth, "", "application/json"), 404, "no job");
}

TEST_F(Server, PathsOutsideTheDataRootsAreRefused) {
  auto c = client();
  expect_error(c.Post("/v1/detect", json{{"path", "/etc/passwd"}}.dump(), "application/json"), 403, "outside");
  expect_error(c.Post("/v1/detect", json{{"path", root_->file("data/../../etc/passwd")}}.dump(), "application/json"),
               403, "outside");
  std::filesystem::create_symlink("/etc/hostname", root_->file("data/link.bin"));
  expect_error(c.Post("/v1/detect", json{{"path", root_->file("data/link.bin")}}.dump(), "application/json"), 403,
               "outside");
  expect_error(c.Post("/v1/detect", json{{"path", root_->file("data/missing.bin")}}.dump(), "application/json"), 404,
               "no such file");
}

TEST_F(Server, LoadingAModelNeedsTheKeyAndKeepsTheOldOneOnFailure) {
  auto c = client();
  expect_error(c.Post("/v1/models/load", json{{"name", "cpu_default.ckpt"}}.dump(), "application/json"), 401,
               "Authorization");
  httplib::Headers wrong = {{"Authorization", "Bearer nope"}};
  expect_error(c.Post("/v1/models/load", wrong, json{{"name", "cpu_default.ckpt"}}.dump(), "application/json"), 401,
               "wrong API key");
  httplib::Headers key = {{"Authorization", "Bearer " + kKey}};
  testing::write_text(root_->file("data/broken.ckpt"), "garbage");
  expect_error(
      c.Post("/v1/models/load", key, json{{"path", root_->file("data/broken.ckpt")}}.dump(), "application/json"), 422,
      "damaged or not a voxeld checkpoint");
  expect_error(c.Post("/v1/models/load", key, json{{"name", "absent.ckpt"}}.dump(), "application/json"), 404,
               "absent.ckpt");
  auto r = c.Get("/ready");
  EXPECT_EQ(r->status, 200);  // the old model still serves
  r = c.Post("/v1/models/load", key, json{{"name", "cpu_default.ckpt"}}.dump(), "application/json");
  ASSERT_EQ(r->status, 200) << r->body;
  EXPECT_EQ(json::parse(r->body)["config_name"], "cpu_default");
}

TEST_F(Server, MetricsCountRequestsAndStages) {
  auto c = client();
  c.Get("/health");
  c.Post("/v1/detect", std::string(64, '\0'), "application/octet-stream");
  auto r = c.Get("/metrics");
  ASSERT_EQ(r->status, 200);
  EXPECT_NE(r->body.find("voxeld_http_requests_total{route=\"/health\",status=\"200\"}"), std::string::npos) << r->body;
  EXPECT_NE(r->body.find("voxeld_detect_stage_seconds_bucket{stage=\"backbone_2d\""), std::string::npos);
  EXPECT_NE(r->body.find("voxeld_model_info{model=\"cpu_default\",config=\"cpu_default\""), std::string::npos);
  EXPECT_NE(r->body.find("voxeld_detect_queue_depth"), std::string::npos);
}

// --api-key-file keeps the key out of /proc/PID/cmdline; the key is compared whole (a prefix or a longer key is
// wrong), and a missing or empty key file, or a key given twice, is a clear error at start.
TEST(ServerLifecycle, TheKeyCanComeFromAFile) {
  if (!std::filesystem::exists(kModel)) GTEST_SKIP() << "no model at " << kModel;
  testing::TempDir dir;
  testing::write_text(dir.file("key"), "from-a-file\n");
  testing::ServerProcess server({"--model", kModel, "--api-key-file", dir.file("key"), "--state-dir", dir.file("s")});
  httplib::Client c("127.0.0.1", server.port());
  auto load = [&](const std::string& key) {
    return c.Post("/v1/models/load", {{"Authorization", "Bearer " + key}}, "{}", "application/json");
  };
  for (const std::string bad : {"wrong", "from-a-fil", "from-a-file2"}) expect_error(load(bad), 401, "wrong API key");
  expect_error(load(""), 401, "Authorization");
  expect_error(load("from-a-file"), 400, "give exactly one of");  // past the key check
  const std::string voxeld = VOXELD_BINARY;
  auto start_fails = [&](const std::string& args, const std::string& fragment, int code) {
    const std::string out = dir.file("out.txt");
    const int rc = std::system((voxeld + " serve --port 0 " + args + " > " + out + " 2>&1").c_str());
    EXPECT_TRUE(WIFEXITED(rc) && WEXITSTATUS(rc) == code) << args;
    const std::string said = text::read_file(out);
    EXPECT_NE(said.find(fragment), std::string::npos) << said;
  };
  start_fails("--api-key-file " + dir.file("missing"), dir.file("missing") + ": no such file", 1);
  testing::write_text(dir.file("empty"), "\n");
  start_fails("--api-key-file " + dir.file("empty"), "the key file is empty", 2);
  start_fails("--api-key K --api-key-file " + dir.file("key"), "give the key once", 2);
}

using testing::RawConnection;

// Slow and idle clients hold connections, not the server: with 4 ready HTTP threads, 4 clients sending their
// headers a byte at a time and 4 claiming a body they never send, health, readiness and detection answer at once;
// the server closes the slow ones at their deadlines; past --max-connections a new connection gets a JSON 503.
TEST(ServerLifecycle, SlowClientsHoldTheirConnectionsNotTheServer) {
  if (!std::filesystem::exists(kModel)) GTEST_SKIP() << "no model at " << kModel;
  testing::TempDir dir;
  testing::ServerProcess server({"--model", kModel, "--state-dir", dir.file("s"), "--http-threads", "4",
                                 "--header-timeout", "2", "--max-connections", "12"});
  std::vector<std::unique_ptr<RawConnection>> trickle, stalled;
  for (int i = 0; i < 4; ++i) {
    trickle.push_back(std::make_unique<RawConnection>(server.port()));
    stalled.push_back(std::make_unique<RawConnection>(server.port()));
    ASSERT_TRUE(
        stalled.back()->send_text("POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Type: "
                                  "application/octet-stream\r\nContent-Length: 100000\r\n\r\n"));
  }
  const std::string request = "GET /health HTTP/1.1\r\nHost: x\r\n";
  std::atomic<bool> stop{false};
  std::thread trickler([&] {
    for (size_t k = 0; k < request.size() && !stop; ++k) {
      for (auto& t : trickle) t->send_text(std::string(1, request[k]));
      std::this_thread::sleep_for(std::chrono::milliseconds(300));
    }
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  httplib::Client c("127.0.0.1", server.port());
  c.set_read_timeout(5, 0);
  for (const char* route : {"/health", "/ready"}) {
    const auto start = std::chrono::steady_clock::now();
    auto r = c.Get(route);
    ASSERT_TRUE(r) << route;
    EXPECT_EQ(r->status, 200);
    EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 1.0) << route;
  }
  auto det = c.Post("/v1/detect", std::string(64 * 16, '\0'), "application/octet-stream");
  ASSERT_TRUE(det);
  EXPECT_EQ(det->status, 200) << det->body;
  // A POST without Content-Length has no body (HTTP/1.1): answered at once, not after httplib's 30 s read timeout.
  {
    RawConnection no_length(server.port());
    ASSERT_TRUE(no_length.send_text("POST /v1/detect HTTP/1.1\r\nHost: x\r\n\r\n"));
    std::string said;
    no_length.closed_within(1.0, &said);  // the answer within the second (the connection may stay open)
    EXPECT_NE(said.find("HTTP/1.1 400"), std::string::npos) << said;
    EXPECT_NE(said.find("needs 'Content-Length'"), std::string::npos) << said;
  }
  // Their deadlines: headers within 2 s; a 100 kB body within 2 s + 100 kB at 256 KiB/s.
  for (auto& t : trickle) EXPECT_TRUE(t->closed_within(4.0)) << "a client trickling its headers was not closed";
  for (auto& t : stalled) EXPECT_TRUE(t->closed_within(3.0)) << "a client stalling its body was not closed";
  stop = true;
  trickler.join();
  // The connection cap: 12 held (opened 20 ms apart: httplib listens with a backlog of 5, and a burst waits for
  // SYN retries), the next one is told so.
  std::vector<std::unique_ptr<RawConnection>> held;
  for (int i = 0; i < 12; ++i) {
    held.push_back(std::make_unique<RawConnection>(server.port()));
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  RawConnection one_more(server.port());
  std::string said;
  EXPECT_TRUE(one_more.closed_within(2.0, &said));
  EXPECT_NE(said.find("503"), std::string::npos) << said;
  EXPECT_NE(said.find("too many connections"), std::string::npos) << said;
  held.clear();
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  auto after = c.Get("/health");
  ASSERT_TRUE(after);
  EXPECT_EQ(after->status, 200);
}

// A burst of new kept-alive connections: each gets a thread of its own. The pool once counted a woken but not yet
// running thread as idle, so of 16 clients connecting at once some waited behind kept-alive connections until the
// header deadline cut them (found by the soak benchmark: 3 of 16 at its start).
TEST(ServerLifecycle, ABurstOfKeptAliveConnectionsIsServedAtOnce) {
  if (!std::filesystem::exists(kModel)) GTEST_SKIP() << "no model at " << kModel;
  testing::TempDir dir;
  testing::ServerProcess server(
      {"--model", kModel, "--state-dir", dir.file("s"), "--http-threads", "2", "--header-timeout", "2"});
  constexpr int kClients = 16;
  std::atomic<int> ready{0}, answered{0};
  std::vector<std::string> failures(kClients);
  std::vector<std::thread> clients;
  for (int i = 0; i < kClients; ++i) {
    clients.emplace_back([&, i] {
      httplib::Client c("127.0.0.1", server.port());
      c.set_keep_alive(true);
      c.set_read_timeout(10, 0);
      ++ready;
      while (ready < kClients) std::this_thread::yield();
      // Three answers on the one connection, 1.2 s apart (within its own deadline), so that a connection queued
      // behind it would pass its 2 s header deadline.
      for (int k = 0; k < 3; ++k) {
        auto r = c.Get("/health");
        if (!r || r->status != 200) {
          failures[static_cast<size_t>(i)] =
              "request " + std::to_string(k) + ": " + (r ? std::to_string(r->status) : httplib::to_string(r.error()));
          return;
        }
        ++answered;
        std::this_thread::sleep_for(std::chrono::milliseconds(1200));
      }
    });
  }
  for (auto& t : clients) t.join();
  for (int i = 0; i < kClients; ++i) EXPECT_EQ(failures[static_cast<size_t>(i)], "") << "client " << i;
  EXPECT_EQ(answered.load(), 3 * kClients);
}

TEST(ServerLifecycle, SigtermStopsCleanly) {
  if (!std::filesystem::exists(kModel)) GTEST_SKIP() << "no model at " << kModel;
  ServerProcess server({});
  const int status = server.stop_and_wait();
  EXPECT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0);
}

}  // namespace
}  // namespace voxeld
