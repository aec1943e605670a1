// Tracking streams on the real server over loopback: a car driving through two scans keeps one id and gets its
// velocity, from its own motion or from the poses; streams are listed, read, deleted, bounded, idle out, and take
// their frames in order.
// Eigen (through the simulator) before httplib, whose <resolv.h> defines a `_res` macro that breaks Eigen.
#include "sim/lidar.h"
#include "sim/scene.h"

#include <gtest/gtest.h>
#include <httplib.h>

#include <cmath>
#include <filesystem>
#include <future>
#include <nlohmann/json.hpp>
#include <thread>

#include "support/api_expect.h"
#include "support/server_process.h"
#include "support/test_support.h"

using nlohmann::json;

namespace voxeld {
namespace {

const std::string kModel = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt";
const std::string kKey = "streams-key";

// A simulated scan (ground and one car at (x, y) in the sensor's frame, heading along x; with `parked`, six more
// cars standing along the road) as KITTI .bin bytes.
std::string scan_with_car(double x, double y, bool parked = false) {
  sim::Rng rng(11);
  sim::Scene scene;
  sim::ObjectShape shape = sim::draw_object_shape(rng, "Car");
  sim::add_object(scene, rng, shape, x, y, scene.ground.height(x, y), 0.0);
  for (int i = 0; parked && i < 6; ++i) {
    const double px = 8 + 7.0 * i, py = i % 2 == 0 ? -6 : 7;
    sim::add_object(scene, rng, sim::draw_object_shape(rng, "Car"), px, py, scene.ground.height(px, py), 0.1 * i);
  }
  const sim::Scan scan = sim::scan_scene(scene, sim::LidarModel{}, rng);
  std::vector<float> row_major(static_cast<size_t>(scan.points.size()));
  for (Eigen::Index i = 0; i < scan.points.rows(); ++i)
    for (int c = 0; c < 4; ++c) row_major[static_cast<size_t>(i * 4 + c)] = scan.points(i, c);
  return std::string(reinterpret_cast<const char*>(row_major.data()), row_major.size() * sizeof(float));
}

// The answer's most confident car.
json best_car(const json& answer) {
  json best;
  for (const json& d : answer["detections"])
    if (d["label"] == "Car" && (best.is_null() || d["score"].get<double>() > best["score"].get<double>())) best = d;
  return best;
}

class Streams : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!std::filesystem::exists(kModel)) GTEST_SKIP() << "no model at " << kModel;
  }
  std::unique_ptr<testing::ServerProcess> serve(const std::vector<std::string>& extra = {}) {
    std::vector<std::string> args = {"--model", kModel, "--api-key", kKey, "--state-dir", dir_.file("state")};
    args.insert(args.end(), extra.begin(), extra.end());
    return std::make_unique<testing::ServerProcess>(args);
  }
  static httplib::Result frame(httplib::Client& c, const std::string& stream, const std::string& query,
                               const std::string& cloud) {
    return c.Post("/v1/streams/" + stream + "/frames" + query, cloud, "application/octet-stream");
  }
  testing::TempDir dir_;
};

TEST_F(Streams, ACarDrivingThroughTwoScansKeepsItsIdAndGetsItsVelocity) {
  auto server = serve();
  httplib::Client c = server->client();
  // 5 m in 0.5 s along x: 10 m/s.
  const auto first = frame(c, "drive", "?timestamp=0", scan_with_car(12, 2));
  ASSERT_TRUE(first && first->status == 200) << (first ? first->body : "no answer");
  const auto second = frame(c, "drive", "?timestamp=0.5", scan_with_car(17, 2));
  ASSERT_TRUE(second && second->status == 200) << (second ? second->body : "no answer");
  const json a = best_car(json::parse(first->body)), b = best_car(json::parse(second->body));
  ASSERT_FALSE(a.is_null()) << first->body;
  ASSERT_FALSE(b.is_null()) << second->body;
  ASSERT_TRUE(a["track_id"].is_number()) << a;
  EXPECT_EQ(a["track_id"], b["track_id"]) << "one car, one id";
  EXPECT_EQ(b["hits"], 2);
  EXPECT_EQ(b["age"], 2);
  EXPECT_NEAR(b["velocity"][0].get<double>(), 10.0, 1.5) << b;
  EXPECT_NEAR(b["velocity"][1].get<double>(), 0.0, 1.0) << b;
  EXPECT_EQ(json::parse(second->body)["stream"]["frame"], 2);

  // The same scan twice, the sensor 5 m on along x in the second (its pose): the car moved with it, 10 m/s.
  const std::string same = scan_with_car(12, 2);
  ASSERT_EQ(frame(c, "posed", "?timestamp=0&pose=1,0,0,0,0,1,0,0,0,0,1,0", same)->status, 200);
  const auto moved = frame(c, "posed", "?timestamp=0.5&pose=1,0,0,5,0,1,0,0,0,0,1,0", same);
  ASSERT_TRUE(moved && moved->status == 200) << (moved ? moved->body : "");
  EXPECT_NEAR(best_car(json::parse(moved->body))["velocity"][0].get<double>(), 10.0, 1.5) << moved->body;

  // Ego-motion by ICP: the same scan twice is a sensor that stood still, and the stream holds the scan between frames.
  const std::string street = scan_with_car(12, 2, true);
  ASSERT_EQ(frame(c, "icp", "?timestamp=0&ego_motion=icp", street)->status, 200);
  const auto still = frame(c, "icp", "?timestamp=0.5&ego_motion=icp", street);
  ASSERT_TRUE(still && still->status == 200) << (still ? still->body : "");
  EXPECT_NEAR(best_car(json::parse(still->body))["velocity"][0].get<double>(), 0.0, 1.0) << still->body;
  const json icp = json::parse(c.Get("/v1/streams/icp")->body);
  EXPECT_GT(icp["state_bytes"].get<double>(), street.size() * 0.9) << icp;
  EXPECT_EQ(icp["registration_failures"], 0) << icp;

  // Read, list, delete.
  const auto read = c.Get("/v1/streams/drive");
  ASSERT_TRUE(read && read->status == 200);
  const json r = json::parse(read->body);
  EXPECT_EQ(r["frames"], 2);
  ASSERT_GE(r["tracks"].size(), 1u);
  bool found = false;
  for (const json& t : r["tracks"])
    if (t["id"] == b["track_id"]) {
      found = true;
      EXPECT_NEAR(t["box"][0].get<double>(), 17.0, 1.0) << t;
      EXPECT_NEAR(t["velocity"][0].get<double>(), 10.0, 1.5) << t;
    }
  EXPECT_TRUE(found) << r;
  const json list = json::parse(c.Get("/v1/streams")->body);
  EXPECT_EQ(list["streams"].size(), 3u) << list;
  const auto deleted = c.Delete("/v1/streams/drive");
  ASSERT_TRUE(deleted && deleted->status == 200);
  testing::expect_error(c.Get("/v1/streams/drive"), 404, "no stream 'drive'");
}

TEST_F(Streams, FramesComeInOrderAndBadFramesAreRefused) {
  auto server = serve({"--max-streams", "2", "--stream-idle-seconds", "1"});
  httplib::Client c = server->client();
  const std::string cloud = scan_with_car(15, 0);
  ASSERT_EQ(frame(c, "a", "?timestamp=10", cloud)->status, 200);
  testing::expect_error(frame(c, "a", "?timestamp=10", cloud), 409, "not after the stream's last frame");
  testing::expect_error(frame(c, "a", "?timestamp=11&association=iou", cloud), 409, "other tracker options");
  testing::expect_error(frame(c, "b", "?pose=1,2,3", cloud), 400, "pose has 3 numbers");
  testing::expect_error(frame(c, "b", "?pose=2,0,0,0,0,1,0,0,0,0,1,0", cloud), 422, "not a rotation");
  testing::expect_error(frame(c, "b", "?birth_score=2", cloud), 422, "birth_score");
  testing::expect_error(frame(c, "b", "?association=nearest", cloud), 400, "association 'nearest'");
  testing::expect_error(frame(c, "b", "?ego_motion=icp&pose=1,0,0,0,0,1,0,0,0,0,1,0", cloud), 400, "not both");
  testing::expect_error(frame(c, "-x", "", cloud), 400, "stream name");
  testing::expect_error(frame(c, "b", "?format=png", cloud), 400, "a stream answers JSON");
  ASSERT_EQ(frame(c, "b", "", cloud)->status, 200);
  testing::expect_error(frame(c, "c", "", cloud), 503, "--max-streams");
  // Four frames at once to one stream: each applied alone, numbered 1 to 4.
  std::vector<std::future<int>> sent;
  for (int i = 0; i < 4; ++i)
    sent.push_back(std::async(std::launch::async, [&] {
      httplib::Client own = server->client();
      const auto r = frame(own, "b", "", cloud);
      return r && r->status == 200 ? json::parse(r->body)["stream"]["frame"].get<int>() : -1;
    }));
  std::vector<int> numbers;
  for (auto& f : sent) numbers.push_back(f.get());
  std::sort(numbers.begin(), numbers.end());
  EXPECT_EQ(numbers, (std::vector<int>{2, 3, 4, 5}));
  // Idle past a second: dropped, and its place is free again.
  std::this_thread::sleep_for(std::chrono::milliseconds(1500));
  EXPECT_EQ(json::parse(c.Get("/v1/streams")->body)["streams"].size(), 0u);
  EXPECT_EQ(frame(c, "c", "", cloud)->status, 200);
  EXPECT_EQ(c.Get("/health")->status, 200);
}

}  // namespace
}  // namespace voxeld
