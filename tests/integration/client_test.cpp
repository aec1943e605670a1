// voxeld-client against the real server on loopback: detection (JSON, KITTI lines, pictures), models, a train job
// followed to the end with --wait, job listing and artifacts, and the exit code of each kind of failure.
#include <gtest/gtest.h>

#include <array>
#include <atomic>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <thread>

#include "common/text.h"
#include "support/server_process.h"
#include "support/test_support.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace voxeld {
namespace {

const std::string kModel = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt";

struct RunResult {
  int exit_code;
  std::string out;  // stdout
  std::string err;  // stderr
};

RunResult run_client(const std::string& args, const std::string& env = "") {
  testing::TempDir tmp;
  const std::string command =
      env + " " + VOXELD_CLIENT + " " + args + " 2> " + tmp.file("err");  // stdout through the pipe
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return {-1, "", "popen failed"};
  std::string out;
  std::array<char, 4096> buffer{};
  size_t n;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0) out.append(buffer.data(), n);
  const int status = pclose(pipe);
  std::ifstream err_in(tmp.file("err"));
  std::string err((std::istreambuf_iterator<char>(err_in)), std::istreambuf_iterator<char>());
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out, err};
}

class Client : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(kModel)) GTEST_SKIP() << "no model at " << kModel;
    server_ = std::make_unique<testing::ServerProcess>(
        std::vector<std::string>{"--model", kModel, "--api-key", "ck", "--state-dir", dir_.file("state"), "--model-dir",
                                 std::string(VOXELD_SOURCE_DIR) + "/model/zoo"});
    url_ = "--url http://127.0.0.1:" + std::to_string(server_->port());
  }
  testing::TempDir dir_;
  std::unique_ptr<testing::ServerProcess> server_;
  std::string url_;
};

TEST_F(Client, DetectsModelsAndHealth) {
  // A SynthKITTI frame: the client works without ../shared.
  const std::string sim = dir_.file("sim");
  ASSERT_EQ(
      std::system((std::string(VOXELD_BINARY) + " simulate --out " + sim + " --frames 2 --seed 3 > /dev/null").c_str()),
      0);
  const std::string cloud = sim + "/training/velodyne/000000.bin", calib = sim + "/training/calib/000000.txt";
  RunResult r = run_client(url_ + " detect " + cloud + " --calib " + calib);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const json one = json::parse(r.out);
  EXPECT_EQ(one["file"], cloud);
  ASSERT_TRUE(one["detections"].is_array());
  ASSERT_FALSE(one["detections"].empty()) << "the committed model finds the cars of a SynthKITTI frame";
  EXPECT_TRUE(one["detections"][0].contains("camera_box"));

  // --first-stage-only reaches the server (a one-stage model: the same boxes, no RoI head time).
  r = run_client(url_ + " detect " + cloud + " --calib " + calib + " --first-stage-only");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(json::parse(r.out)["detections"], one["detections"]);
  EXPECT_EQ(json::parse(r.out)["timings_ms"]["roi_head"], 0.0);

  r = run_client(url_ + " detect " + cloud + " " + sim + "/training/velodyne/000001.bin");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(json::parse(r.out).size(), 2u);  // one answer a file

  // --fov full reaches the server: all around the sensor, camera fields only for the boxes in view.
  r = run_client(url_ + " detect " + cloud + " --calib " + calib + " --fov full");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const json full = json::parse(r.out);
  EXPECT_EQ(full["fov"], "full");
  EXPECT_EQ(one["fov"], "front");
  EXPECT_TRUE(full.contains("camera_view_note")) << r.out;
  for (const json& d : full["detections"]) EXPECT_EQ(d.contains("camera_box"), d["in_camera_view"].get<bool>());
  r = run_client(url_ + " detect " + cloud + " --fov sideways");
  EXPECT_EQ(r.exit_code, 2) << r.err;  // usage, said before any request
  EXPECT_NE(r.err.find("--fov"), std::string::npos) << r.err;

  r = run_client(url_ + " detect " + cloud + " --calib " + calib + " --format kitti");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(r.out.rfind("Car ", 0), 0u) << r.out;

  r = run_client(url_ + " detect " + cloud + " --calib " + calib + " --image " + sim +
                 "/training/image_2/000000.png --format png --view camera --out " + dir_.file("pics"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(fs::file_size(dir_.file("pics/000000.png")) > 1000);

  // A person's forms: a table a detection a line, `models` alone lists; and a PCD cloud, which the server reads too.
  r = run_client(url_ + " detect " + cloud + " --format table");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find("CLASS"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("  Car "), std::string::npos) << r.out;
  r = run_client(url_ + " models");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(json::parse(r.out)["available"].dump().find("cpu_default.ckpt"), std::string::npos) << r.out;
  {
    const std::string bytes = text::read_file(cloud);
    const size_t n = bytes.size() / 16;
    std::ofstream pcd(dir_.file("cloud.pcd"));
    pcd << std::setprecision(9);  // every float exactly
    pcd << "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH " << n
        << "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " << n << "\nDATA ascii\n";
    for (size_t i = 0; i < n; ++i) {
      float p[4];
      std::memcpy(p, bytes.data() + 16 * i, 16);
      pcd << p[0] << " " << p[1] << " " << p[2] << " " << p[3] << "\n";
    }
  }
  r = run_client(url_ + " detect " + cloud);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const size_t from_bin = json::parse(r.out)["detections"].size();
  EXPECT_GT(from_bin, 0u);
  r = run_client(url_ + " detect " + dir_.file("cloud.pcd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(json::parse(r.out)["detections"].size(), from_bin) << r.out;

  r = run_client(url_ + " health");
  EXPECT_EQ(r.exit_code, 0);
  EXPECT_NE(r.out.find("\"ready\""), std::string::npos);
  r = run_client(url_ + " models list");
  EXPECT_NE(r.out.find("cpu_default.ckpt"), std::string::npos);
  r = run_client(url_ + " models load --name cpu_default.ckpt", "VOXELD_API_KEY=ck");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find("serving"), std::string::npos);

  // A second model under a name: detection by its name, shown, unloaded; an unknown name is a client-side error.
  r = run_client(url_ + " models load --name cpu_default_roi.ckpt --as second", "VOXELD_API_KEY=ck");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find(" as second "), std::string::npos) << r.out;
  r = run_client(url_ + " detect " + cloud + " --model second");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(json::parse(r.out)["model_name"], "second");
  r = run_client(url_ + " models show second");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(json::parse(r.out)["config_name"], "cpu_default_roi");
  r = run_client(url_ + " models unload second", "VOXELD_API_KEY=ck");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = run_client(url_ + " detect " + cloud + " --model second");
  EXPECT_EQ(r.exit_code, 4) << r.out;  // HTTP 404
  EXPECT_NE(r.err.find("no model 'second'"), std::string::npos) << r.err;
}

TEST_F(Client, TrainsWithAProgressBarAndListsTheJob) {
  RunResult r = run_client(url_ + " --api-key ck jobs train --data synthkitti:8:2 --epochs 1 --wait");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(r.out.rfind("job 1 ", 0), 0u) << r.out;  // queued, or running already
  EXPECT_NE(r.out.find("checkpoint: "), std::string::npos) << r.out;
  EXPECT_NE(r.err.find("] 100%  job 1 succeeded"), std::string::npos) << r.err;  // the bar's last line
  r = run_client(url_ + " jobs list");
  EXPECT_NE(r.out.find("succeeded"), std::string::npos) << r.out;
  r = run_client(url_ + " jobs artifacts 1");
  EXPECT_NE(r.out.find("train/latest.ckpt"), std::string::npos) << r.out;
  r = run_client(url_ + " jobs artifacts 1 --get train/losses.csv --out " + dir_.file("losses.csv"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(fs::exists(dir_.file("losses.csv")));
  r = run_client(url_ + " jobs show 1");
  EXPECT_EQ(json::parse(r.out)["state"], "succeeded");
}

// The seed's ablation through the job API, at a toy budget: rows (a) and (e), (e) with two seeds, one train and
// one eval job each, the report with its tables, verdicts and figures; a second run needs a clean server or --resume,
// which reuses the jobs that succeeded.
TEST_F(Client, ReproducesTable1RowsThroughTheJobApi) {
  const std::string out = dir_.file("t1/table1.md");
  const std::string args =
      url_ + " --api-key ck reproduce-table1 --rows ae --frames 8 --epochs 1 --seeds 1,2 " + "--real none --out " + out;
  RunResult r = run_client(args);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("row (e) seed 2 train: job 5"), std::string::npos) << r.err;
  const std::string md = testing::read_text(out);
  EXPECT_NE(md.find("| (a) | Hand-crafted BEV baseline | 77.32 |"), std::string::npos) << md;
  size_t e_rows = 0;
  for (size_t at = md.find("| (e) | VoxelNet"); at != std::string::npos; at = md.find("| (e) | VoxelNet", at + 1))
    ++e_rows;
  EXPECT_EQ(e_rows, 2u) << md;
  EXPECT_NE(md.find("Row (e) over 2 seeds: 3D AP40"), std::string::npos) << md;
  EXPECT_NE(md.find("- (a) -> (e): 3D AP40"), std::string::npos) << md;
  EXPECT_NE(md.find("voxeld train --config cpu_default --set aug_bank_objects=0"), std::string::npos) << md;
  // Each row's jobs are named with the state directory they ran under (ids are unique within one server only).
  EXPECT_NE(md.find("| (e) | 2 | " + dir_.file("state") + " | 5 | 6 |"), std::string::npos) << md;
  // Row (e)'s 3D middle layers are the served models' sparse ones unless --middle conv3d asks for VoxelNet's.
  EXPECT_NE(md.find("aug_object_translation = 1.0, middle = sparse, vfe = stacked"), std::string::npos) << md;
  EXPECT_EQ(md.find("Real KITTI frames"), std::string::npos);  // --real none
  for (const char* png : {"t1/table1_e_losses.png", "t1/table1_e_iou.png"})
    EXPECT_EQ(testing::read_text(dir_.file(png)).substr(1, 3), "PNG") << png;
  // Measured from a clean state only, unless a cut-short run is resumed.
  r = run_client(args);
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("clean state"), std::string::npos) << r.err;
  // A resumed run takes the finished rows kept beside the report (OUT.rows.json), on this server or on a machine
  // without their jobs (here: without the jobs' manifest), under the same protocol only.
  r = run_client(args + " --resume");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("row (e) seed 2: measured before (table1.rows.json)"), std::string::npos) << r.err;
  EXPECT_EQ(json::parse(run_client(url_ + " jobs list --json").out)["jobs"].size(), 6u);  // nothing ran again
  fs::remove(dir_.file("t1/table1.jobs.json"));
  fs::remove(out);
  r = run_client(args + " --resume");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("row (e) seed 2: measured before (table1.rows.json)"), std::string::npos) << r.err;
  EXPECT_EQ(json::parse(run_client(url_ + " jobs list --json").out)["jobs"].size(), 6u);
  EXPECT_EQ(testing::read_text(out),
            md.substr(0, md.find("(this command:")) + testing::read_text(out).substr(md.find("(this command:")));
  EXPECT_NE(md.find("against a `voxeld serve` started on a clean state directory"), std::string::npos) << md;
  // Rows measured by another server (here: row (a)'s commands name another state directory) are said to be.
  {
    json rows = json::parse(testing::read_text(dir_.file("t1/table1.rows.json")));
    for (json& c : rows["rows"]["row (a) seed 1"]["commands"]) {
      std::string text = c.get<std::string>();
      for (size_t at = text.find(dir_.file("state")); at != std::string::npos; at = text.find(dir_.file("state")))
        text.replace(at, dir_.file("state").size(), "/elsewhere/state");
      c = text;
    }
    std::ofstream(dir_.file("t1/table1.rows.json")) << rows.dump();
  }
  r = run_client(args + " --resume");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string merged = testing::read_text(out);
  EXPECT_NE(merged.find("against 2 `voxeld serve` state directories"), std::string::npos) << merged;
  EXPECT_NE(merged.find("| (a) | 1 | /elsewhere/state | 1 |"), std::string::npos) << merged;
  std::string longer = args;
  longer.replace(longer.find("--epochs 1"), 10, "--epochs 2");
  r = run_client(longer + " --resume");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("measured with epochs = 1, this run asks 2"), std::string::npos) << r.err;
  std::ofstream(dir_.file("t1/table1.rows.json")) << R"({"rows": {}})";  // no protocol
  r = run_client(args + " --resume");
  EXPECT_EQ(r.exit_code, 4) << r.err;
  EXPECT_NE(r.err.find("table1.rows.json: not the JSON a run writes"), std::string::npos) << r.err;
}

// Training every row to its plateau: each epoch validated, the learning curve in the report and as a picture; a row
// whose train job was cancelled part-way is resumed from its checkpoint by --resume, not trained again.
TEST_F(Client, ReproducesTable1ToThePlateauAndResumesACancelledRow) {
  const std::string out = dir_.file("t1/table1.md");
  const std::string args = url_ +
                           " --api-key ck reproduce-table1 --rows a --frames 16 --epochs 4 --patience 1 "
                           "--min-delta 100 --real none --out " +
                           out;
  std::atomic<bool> cancelled{false};
  std::thread canceller([&] {
    httplib::Client c = server_->client();
    const httplib::Headers auth = {{"Authorization", "Bearer ck"}};
    for (int i = 0; i < 1200 && !cancelled; ++i) {
      auto r = c.Get("/v1/jobs/1", auth);
      if (r && r->status == 200 && json::parse(r->body)["progress"].value("step", 0) >= 1) {
        auto k = c.Delete("/v1/jobs/1", auth);  // cancel
        cancelled = k && (k->status == 202 || k->status == 200);
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  });
  RunResult r = run_client(args);
  canceller.join();
  ASSERT_TRUE(cancelled);
  EXPECT_EQ(r.exit_code, 1) << r.err;  // the row's job did not succeed
  EXPECT_NE(r.err.find("row (a) seed 1 train: job 1 cancelled"), std::string::npos) << r.err;
  r = run_client(args + " --resume");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("row (a) seed 1 train: job 1 (cancelled, resumed)"), std::string::npos) << r.err;
  const json jobs = json::parse(run_client(url_ + " jobs list --json").out)["jobs"];
  EXPECT_EQ(jobs.size(), 2u);  // the train job, resumed, and its eval
  const json train = json::parse(run_client(url_ + " jobs show 1").out);
  const json& epochs = train["epochs"];
  ASSERT_GE(epochs.size(), 2u) << train.dump(1);
  ASSERT_LE(epochs.size(), 4u);
  long samples = 0;
  for (const json& e : epochs) {
    EXPECT_TRUE(e.contains("car_moderate")) << e.dump();  // validated every epoch
    EXPECT_GT(e["samples"].get<long>(), samples);
    samples = e["samples"].get<long>();
  }
  const std::string md = testing::read_text(out);
  EXPECT_NE(md.find("trained to its plateau"), std::string::npos) << md;
  EXPECT_NE(md.find("## Learning curves"), std::string::npos) << md;
  EXPECT_NE(md.find("- (a) seed 1: " + std::to_string(epochs[0]["samples"].get<long>()) + ": "), std::string::npos)
      << md;
  EXPECT_NE(md.find("mean IoU (seed 0.644)"), std::string::npos) << md;
  EXPECT_EQ(testing::read_text(dir_.file("t1/table1_a_curve.png")).substr(1, 3), "PNG");
}

TEST_F(Client, EachKindOfFailureHasItsExitCode) {
  RunResult r = run_client(url_ + " jobs cancel 1 --bogus");
  EXPECT_EQ(r.exit_code, 2) << r.err;  // usage
  r = run_client("--url http://127.0.0.1:1 health");
  EXPECT_EQ(r.exit_code, 3) << r.err;  // no connection
  EXPECT_NE(r.err.find("cannot reach http://127.0.0.1:1"), std::string::npos) << r.err;
  r = run_client(url_ + " reproduce-table1 --middle dense");
  EXPECT_EQ(r.exit_code, 2) << r.err;  // neither conv3d nor sparse
  EXPECT_NE(r.err.find("--middle"), std::string::npos) << r.err;
  r = run_client(url_ + " jobs show 77");
  EXPECT_EQ(r.exit_code, 4) << r.err;  // 4xx
  EXPECT_NE(r.err.find("HTTP 404 not_found: no job 77"), std::string::npos) << r.err;
  r = run_client(url_ + " jobs train --data synthkitti:8");  // no key
  EXPECT_EQ(r.exit_code, 4);
  EXPECT_NE(r.err.find("HTTP 401"), std::string::npos) << r.err;
  r = run_client(url_ + " detect /nonexistent.bin");
  EXPECT_EQ(r.exit_code, 2) << r.err;  // a file that does not exist is a usage error, said before any request
}

}  // namespace
}  // namespace voxeld

namespace voxeld {
namespace {

// voxeld-client track: two scans of one street as a stream; the same cars keep their ids, written as KITTI tracking
// lines; --keep leaves the stream for `streams`, which shows and deletes it.
TEST_F(Client, TracksAStreamAndManagesStreams) {
  const std::string sim = dir_.file("sim");
  ASSERT_EQ(
      std::system((std::string(VOXELD_BINARY) + " simulate --out " + sim + " --frames 1 --seed 3 > /dev/null").c_str()),
      0);
  fs::create_directories(dir_.file("scans"));
  for (const char* name : {"000000.bin", "000001.bin"})
    fs::copy_file(sim + "/training/velodyne/000000.bin", dir_.file("scans/") + name);
  const std::string files = dir_.file("scans/000000.bin") + " " + dir_.file("scans/000001.bin");
  RunResult r = run_client(url_ + " track " + files + " --calib " + sim + "/training/calib/000000.txt --format kitti");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::map<int, std::set<int>> ids;  // frame -> track ids
  std::istringstream lines(r.out);
  for (std::string line; std::getline(lines, line);) {
    std::istringstream f(line);
    int frame = -1, id = -1;
    f >> frame >> id;
    ids[frame].insert(id);
  }
  ASSERT_FALSE(ids[0].empty()) << r.out;
  EXPECT_EQ(ids[0], ids[1]) << "a parked street: the same ids in both scans\n" << r.out;
  EXPECT_TRUE(json::parse(run_client(url_ + " streams --json").out)["streams"].empty()) << "deleted when done";

  r = run_client(url_ + " track " + files + " --stream kept --keep --format json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const json answers = json::parse(r.out);
  ASSERT_EQ(answers.size(), 2u);
  EXPECT_EQ(answers[1]["stream"]["frame"], 2);
  const json shown = json::parse(run_client(url_ + " streams --show kept --json").out);
  EXPECT_EQ(shown["frames"], 2);
  EXPECT_FALSE(shown["tracks"].empty());
  EXPECT_EQ(run_client(url_ + " streams --delete kept").exit_code, 0);
  r = run_client(url_ + " streams --show kept");
  EXPECT_EQ(r.exit_code, 4) << r.err;
  EXPECT_NE(r.err.find("no stream 'kept'"), std::string::npos) << r.err;
  // A poses file that does not match the clouds: a usage error naming it.
  testing::write_text(dir_.file("poses.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n");
  r = run_client(url_ + " track " + files + " --poses " + dir_.file("poses.txt"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("1 poses for 2 point clouds"), std::string::npos) << r.err;
}

}  // namespace
}  // namespace voxeld
