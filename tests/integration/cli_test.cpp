// Black-box tests of the voxeld binary: what a user typing the README's commands sees.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <regex>

#include "common/text.h"
#include "kitti/dataset.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

using testing::RunResult;

RunResult run_voxeld(const std::string& args) {
  return testing::run_command(VOXELD_BINARY, args);
}

TEST(Cli, RenderRealFrameFromATree) {
  VOXELD_REQUIRE_KITTI();
  testing::TempDir out;
  const RunResult r =
      run_voxeld("render --data " + testing::kitti_dir() + " --frame 000000 --frame 000008 --out " + out.path());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("[2/2] 000008"), std::string::npos) << r.output;
  const ImageSize bev = read_png_size(out.file("000000_bev.png"));
  EXPECT_EQ(bev.width, 800);   // y in [-40, 40] at 0.1 m a pixel
  EXPECT_EQ(bev.height, 704);  // x in [0, 70.4]
  // The camera view keeps the real image's size.
  const ImageSize camera = read_png_size(out.file("000008_camera.png"));
  const ImageSize image = read_png_size(testing::kitti_dir() + "/training/image_2/000008.png");
  EXPECT_EQ(camera.width, image.width);
  EXPECT_EQ(camera.height, image.height);
}

TEST(Cli, RenderLooseFiles) {
  VOXELD_REQUIRE_KITTI();
  testing::TempDir out;
  const std::string t = testing::kitti_dir() + "/training/";
  const RunResult r =
      run_voxeld("render " + t + "velodyne/000003.bin --calib " + t + "calib/000003.txt --labels " + t +
                 "label_2/000003.txt --image " + t + "image_2/000003.png --color reflectance --out " + out.path());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_TRUE(std::filesystem::exists(out.file("000003_bev.png")));
  EXPECT_TRUE(std::filesystem::exists(out.file("000003_camera.png")));
}

TEST(Cli, BadInputsGetClearMessages) {
  testing::TempDir out;
  testing::write_text(out.file("odd.bin"), std::string(18, 'x'));
  RunResult r = run_voxeld("render " + out.file("odd.bin") + " --out " + out.path());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("odd.bin: size 18 bytes is not a multiple of 16"), std::string::npos) << r.output;

  r = run_voxeld("render " + out.file("none.bin") + " --out " + out.path());
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.output.find("none.bin: no such file"), std::string::npos) << r.output;

  testing::write_text(out.file("ok.bin"), std::string(32, '\0'));
  testing::write_text(out.file("labels.txt"), "Car 0 0 0 1 2 3\n");
  r = run_voxeld("render " + out.file("ok.bin") + " --labels " + out.file("labels.txt") + " --out " + out.path());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--labels needs --calib"), std::string::npos) << r.output;

  r = run_voxeld("render --data /nonexistent/kitti --frame 000000 --out " + out.path());
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("/nonexistent/kitti: no such KITTI root"), std::string::npos) << r.output;

  r = run_voxeld("render " + out.file("ok.bin") + " --color purple --out " + out.path());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--color must be height or reflectance"), std::string::npos) << r.output;

  r = run_voxeld("frobnicate");
  EXPECT_NE(r.exit_code, 0);
}

TEST(Cli, BadLabelFileNamesFileAndLine) {
  VOXELD_REQUIRE_KITTI();
  testing::TempDir out;
  const std::string t = testing::kitti_dir() + "/training/";
  testing::write_text(out.file("labels.txt"),
                      "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n"
                      "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71\n");
  const RunResult r = run_voxeld("render " + t + "velodyne/000003.bin --calib " + t + "calib/000003.txt --labels " +
                                 out.file("labels.txt") + " --out " + out.path());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("labels.txt:2: expected 15 fields"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace voxeld

namespace voxeld {
namespace {

TEST(CliEval, ScoresVectorsWritesJsonAndPlots) {
  const std::string vectors = testing::shared_dir() + "/kitti_eval_vectors";
  if (!std::filesystem::exists(vectors + "/expected.json")) GTEST_SKIP() << "no eval vectors at " << vectors;
  testing::TempDir out;
  const RunResult r = run_voxeld("eval --gt " + vectors + "/gt/label_2 --det " + vectors + "/perturb --json " +
                                 out.file("eval.json") + " --plots " + out.file("plots"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("IoU set 'strict' (official)"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("IoU set 'lenient'"), std::string::npos);
  EXPECT_NE(r.output.find("AP40"), std::string::npos);
  EXPECT_NE(r.output.find("AP11"), std::string::npos);
  const std::string json = text::read_file(out.file("eval.json"));
  // The devkit's car 3D moderate AP40 for this set is 33.2958 (expected.json).
  const size_t car = json.find("\"strict\"");
  ASSERT_NE(car, std::string::npos);
  EXPECT_NE(json.find("\"AP40\": 33.29", car), std::string::npos);
  EXPECT_TRUE(std::filesystem::exists(out.file("plots/strict_Car_3d.png")));
  EXPECT_TRUE(std::filesystem::exists(out.file("plots/per_frame_iou.png")));
}

// `voxeld eval` without --plots runs in the front (server/front.cpp, no LibTorch loaded); with --plots, and as
// `voxeld-core eval`, in the core. All three give the same report.
TEST(CliEval, TheFrontScoresAsTheCoreDoes) {
  const std::string vectors = testing::shared_dir() + "/kitti_eval_vectors";
  if (!std::filesystem::exists(vectors + "/expected.json")) GTEST_SKIP() << "no eval vectors at " << vectors;
  testing::TempDir out;
  const std::string args = "eval --gt " + vectors + "/gt/label_2 --det " + vectors + "/perturb --json ";
  const std::string core = (std::filesystem::path(VOXELD_BINARY).parent_path() / "voxeld-core").string();
  const RunResult front = run_voxeld(args + out.file("front.json"));
  const RunResult with_plots = run_voxeld(args + out.file("plots.json") + " --plots " + out.file("plots"));
  const RunResult by_core = testing::run_command(core, args + out.file("core.json"));
  ASSERT_EQ(front.exit_code, 0) << front.output;
  ASSERT_EQ(with_plots.exit_code, 0) << with_plots.output;
  ASSERT_EQ(by_core.exit_code, 0) << by_core.output;
  const std::string report = text::read_file(out.file("front.json"));
  EXPECT_GT(report.size(), 1000u);
  EXPECT_EQ(report, text::read_file(out.file("plots.json")));
  EXPECT_EQ(report, text::read_file(out.file("core.json")));
  // Bad input is the same clear error from the front.
  const RunResult bad = run_voxeld("eval --gt " + out.file("nowhere") + " --det " + vectors + "/perturb");
  EXPECT_EQ(bad.exit_code, 1) << bad.output;
  EXPECT_NE(bad.output.find("nowhere: no such ground-truth directory"), std::string::npos) << bad.output;
}

// Trees whose frame ids collide score as one set with a --det each, in --gt order; any other count is refused.
TEST(CliEval, ADetDirectoryATreeScoresCollidingFrameIdsAsOneSet) {
  const std::string vectors = testing::shared_dir() + "/kitti_eval_vectors";
  if (!std::filesystem::exists(vectors + "/expected.json")) GTEST_SKIP() << "no eval vectors at " << vectors;
  testing::TempDir out;
  std::filesystem::create_directory_symlink(vectors + "/gt/label_2", out.file("gt_again"));
  std::filesystem::create_directory_symlink(vectors + "/perturb", out.file("perturb_again"));
  const std::string once = "eval --classes Car --gt " + vectors + "/gt/label_2 --det " + vectors + "/perturb --json ";
  ASSERT_EQ(run_voxeld(once + out.file("once.json")).exit_code, 0);
  const RunResult twice =
      run_voxeld("eval --classes Car --gt " + vectors + "/gt/label_2 --gt " + out.file("gt_again") + " --det " +
                 vectors + "/perturb --det " + out.file("perturb_again") + " --json " + out.file("twice.json"));
  ASSERT_EQ(twice.exit_code, 0) << twice.output;
  const auto a = nlohmann::json::parse(text::read_file(out.file("once.json")));
  const auto b = nlohmann::json::parse(text::read_file(out.file("twice.json")));
  EXPECT_EQ(b["frames"].get<int>(), 2 * a["frames"].get<int>());
  EXPECT_EQ(b["strict"]["Car"]["num_gt"]["moderate"].get<int>(),
            2 * a["strict"]["Car"]["num_gt"]["moderate"].get<int>());
  EXPECT_EQ(b["per_frame_iou"]["frames"][0]["id"].get<std::string>().substr(0, 2), "1/");
  // One result directory for both: every frame id is selected twice.
  const RunResult shared = run_voxeld("eval --gt " + vectors + "/gt/label_2 --gt " + out.file("gt_again") + " --det " +
                                      vectors + "/perturb");
  EXPECT_EQ(shared.exit_code, 2) << shared.output;  // bad input
  EXPECT_NE(shared.output.find("give each its own result directory"), std::string::npos) << shared.output;
  const RunResult three = run_voxeld("eval --gt " + vectors + "/gt/label_2 --gt " + out.file("gt_again") + " --det " +
                                     vectors + "/perturb --det " + out.file("perturb_again") + " --det " + vectors);
  EXPECT_EQ(three.exit_code, 2);
  EXPECT_NE(three.output.find("need one --det for all or one each (3 given)"), std::string::npos) << three.output;
}

TEST(CliEval, MissingResultsAreCountedAndSaid) {
  VOXELD_REQUIRE_KITTI();
  testing::TempDir out;
  std::filesystem::create_directories(out.file("det"));
  testing::write_text(out.file("det/000000.txt"),
                      "Pedestrian -1 -1 -0.20 712.40 143.00 810.73 307.92 1.89 0.48 1.20 1.84 1.47 8.41 0.01 0.9\n");
  const RunResult r = run_voxeld("eval --gt " + testing::kitti_dir() + "/training/label_2 --det " + out.file("det"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("59 ground-truth frames have no result file"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("Car         bbox    0.70 | not evaluated"), std::string::npos) << r.output;
}

// An empty frame list would score every label as missed (eval) or write nothing (detect): both refuse it.
TEST(CliEval, AnEmptyFrameListIsAnError) {
  testing::TempDir out;
  ASSERT_EQ(run_voxeld("simulate --out " + out.file("synth") + " --frames 2 --seed 5 --no-images").exit_code, 0);
  testing::write_text(out.file("empty.txt"), "\n");
  std::filesystem::create_directories(out.file("det"));
  RunResult r = run_voxeld("eval --gt " + out.file("synth") + "/training/label_2 --det " + out.file("det") +
                           " --frames " + out.file("empty.txt"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("empty.txt: lists no frames"), std::string::npos) << r.output;
  r = run_voxeld("detect --model " + std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt --data " +
                 out.file("synth") + " --frames " + out.file("empty.txt") + " --out " + out.file("det"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("empty.txt: lists no frames"), std::string::npos) << r.output;
}

TEST(CliEval, BadResultLineNamesFileAndLine) {
  VOXELD_REQUIRE_KITTI();
  testing::TempDir out;
  std::filesystem::create_directories(out.file("det"));
  testing::write_text(out.file("det/000001.txt"), "Car -1 -1 0 1 2 3 4 1 1 1 1 1 1 0 0.5\nCar -1 -1 0 1 2 3 4 1 1 1\n");
  const RunResult r = run_voxeld("eval --gt " + testing::kitti_dir() + "/training/label_2 --det " + out.file("det"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("det/000001.txt:2: expected 15 fields"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace voxeld

namespace voxeld {
namespace {

TEST(CliSimulate, WritesATreeThatRendersAndCompares) {
  testing::TempDir out;
  RunResult r = run_voxeld("simulate --out " + out.file("synth") + " --frames 3 --seed 5");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("simulate: 3/3 frames"), std::string::npos) << r.output;  // the progress line
  EXPECT_NE(r.output.find("wrote 3 frames"), std::string::npos) << r.output;
  r = run_voxeld("render --data " + out.file("synth") + " --frame all --out " + out.file("render"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_TRUE(std::filesystem::exists(out.file("render/000002_camera.png")));
  // Turned roads: the same seed's frames are other scenes.
  r = run_voxeld("simulate --out " + out.file("turned") + " --frames 3 --seed 5 --no-images --road-turn 60");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  for (const char* file : {"training/label_2/000001.txt", "training/velodyne/000002.bin"}) {
    EXPECT_NE(text::read_file(out.file(std::string("turned/") + file)),
              text::read_file(out.file(std::string("synth/") + file)))
        << file;
  }

  if (testing::has_kitti()) {
    r = run_voxeld("simulate --compare-to " + testing::kitti_dir() + " --frames 4 --seed 5");
    ASSERT_EQ(r.exit_code, 0) << r.output;
    for (const char* row : {"points a frame", "points a ring, rings 0-7", "range 0-10 m", "reflectance 0.2-0.3",
                            "points on a car, 10-20 m", "largest gap"}) {
      EXPECT_NE(r.output.find(row), std::string::npos) << row << "\n" << r.output;
    }
  }
}

TEST(CliSimulate, BadArgumentsAreClearErrors) {
  RunResult r = run_voxeld("simulate --out /tmp/voxeld-never --frames -2");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--frames must be positive, got -2"), std::string::npos) << r.output;
  testing::TempDir out;
  testing::write_text(out.file("file"), "x");
  r = run_voxeld("simulate --out " + out.file("file") + "/sub --frames 1");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("cannot create directory"), std::string::npos) << r.output;
  r = run_voxeld("simulate --out " + out.file("t") + " --frames 1 --road-turn 200");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--road-turn must be in [0, 180] degrees"), std::string::npos) << r.output;
  r = run_voxeld("simulate --compare-to " + out.path() + " --frames 1 --road-turn 30");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--road-turn applies to the frames written with --out"), std::string::npos) << r.output;
  r = run_voxeld("simulate --backgrounds " + out.path() + " --out " + out.file("h") + " --frames 1 --road-turn 30");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--road-turn and --backgrounds do not combine"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace voxeld

namespace voxeld {
namespace {

const std::string kZooModel = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt";

TEST(CliDetect, OneCloudAsJsonWithStageTimes) {
  VOXELD_REQUIRE_KITTI();
  const std::string t = testing::kitti_dir() + "/training/";
  const RunResult r = run_voxeld("detect --model " + kZooModel + " " + t + "velodyne/000008.bin --calib " + t +
                                 "calib/000008.txt --json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  for (const char* field :
       {"\"detections\"", "\"box\"", "\"camera_box\"", "\"timings_ms\"", "\"backbone_2d\"", "stages (ms): voxelize"}) {
    EXPECT_NE(r.output.find(field), std::string::npos) << field << "\n" << r.output;
  }
}

// --fov full: one cloud detected all around the sensor (boxes behind it too), its picture all around; a KITTI tree's
// result files are the camera's view, so --fov full with --data is refused, as is a name that is no field of view.
TEST(CliDetect, FullFieldOfViewAllAroundTheSensor) {
  VOXELD_REQUIRE_KITTI();
  const std::string t = testing::kitti_dir() + "/training/";
  testing::TempDir dir;
  RunResult r = run_voxeld("detect --model " + kZooModel + " " + t + "velodyne/000008.bin --fov full --json --render " +
                           dir.file("bev"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const size_t start = r.output.find('{'), end = r.output.find("\n}\n");
  ASSERT_TRUE(start != std::string::npos && end != std::string::npos) << r.output;
  const auto answer = nlohmann::json::parse(r.output.substr(start, end + 2 - start));
  EXPECT_EQ(answer["fov"], "full");
  int behind = 0;
  for (const auto& d : answer["detections"]) behind += d["box"][0].get<double>() < 0 ? 1 : 0;
  EXPECT_GT(behind, 0) << "no box behind the sensor:\n" << r.output;
  EXPECT_TRUE(std::filesystem::exists(dir.file("bev/000008_bev.png")));
  r = run_voxeld("detect --model " + kZooModel + " --data " + testing::kitti_dir() + " --frames all --out " +
                 dir.file("out") + " --fov full");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("--fov full: KITTI result files (--data) hold the camera's view only"), std::string::npos)
      << r.output;
  r = run_voxeld("detect --model " + kZooModel + " " + t + "velodyne/000008.bin --fov behind");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("--fov must be front or full, got 'behind'"), std::string::npos) << r.output;
}

// --device on detect, train and serve: cpu runs; on this CPU build of LibTorch cuda is an error naming why, at
// start (exit 1, as for another unsupported request); a device that does not exist is a usage error (exit 2).
TEST(CliDevice, CpuRunsAndCudaIsAClearErrorOnACpuBuild) {
  testing::TempDir out;
  testing::write_text(out.file("cloud.bin"), std::string(64 * 16, '\0'));
  RunResult r = run_voxeld("detect --model " + kZooModel + " " + out.file("cloud.bin") + " --device cpu --json");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  r = run_voxeld("detect --model " + kZooModel + " " + out.file("cloud.bin") + " --device tpu");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("--device 'tpu': expected cpu, cuda or cuda:N"), std::string::npos) << r.output;
  for (const std::string& command : {"detect --model " + kZooModel + " " + out.file("cloud.bin") + " --device cuda",
                                     "train --data " + out.path() + " --out " + out.file("run") + " --device cuda:0",
                                     "serve --port 0 --state-dir " + out.file("state") + " --device cuda"}) {
    r = run_voxeld(command);
    EXPECT_EQ(r.exit_code, 1) << command << "\n" << r.output;
    EXPECT_NE(r.output.find("has no CUDA or sees no GPU"), std::string::npos) << command << "\n" << r.output;
  }
}

TEST(CliDetect, FramesOfATreeToResultFilesThatEvaluate) {
  testing::TempDir out;
  RunResult r = run_voxeld("simulate --out " + out.file("synth") + " --frames 5 --seed 31 --no-images");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = run_voxeld("detect --model " + kZooModel + " --data " + out.file("synth") + " --frames " +
                 out.file("synth/ImageSets/trainval.txt") + " --out " + out.file("results"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_TRUE(std::filesystem::exists(out.file("results/000004.txt")));
  r = run_voxeld("eval --gt " + out.file("synth/training/label_2") + " --det " + out.file("results") +
                 " --classes Car");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("Car         3d"), std::string::npos) << r.output;
}

// A two-stage model from `voxeld train --config cpu_default_roi`, then `voxeld detect` with and without
// --first-stage-only: the RoI head runs (its time in the JSON) or is skipped, and the result files of both evaluate.
TEST(CliDetect, TwoStageModelAndFirstStageOnly) {
  testing::TempDir out;
  RunResult r = run_voxeld("simulate --out " + out.file("synth") + " --frames 6 --seed 32 --no-images");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = run_voxeld("train --config cpu_default_roi --data " + out.file("synth") + ":trainval --epochs 1 --out " +
                 out.file("run"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("roi conf"), std::string::npos) << r.output;  // the progress line shows the RoI losses
  const std::string model = out.file("run/latest.ckpt");
  const std::string cloud = out.file("synth/training/velodyne/000001.bin");
  auto roi_ms = [](const std::string& output) {
    const size_t at = output.find("\"roi_head\":");
    return at == std::string::npos ? -1.0 : std::stod(output.substr(at + 11));
  };
  r = run_voxeld("detect --model " + model + " " + cloud + " --json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_GT(roi_ms(r.output), 0) << r.output;
  r = run_voxeld("detect --model " + model + " " + cloud + " --json --first-stage-only");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(roi_ms(r.output), 0) << r.output;
  for (const auto& [flag, dir] :
       std::vector<std::pair<std::string, std::string>>{{"", "two_stage"}, {" --first-stage-only", "first_stage"}}) {
    r = run_voxeld("detect --model " + model + " --data " + out.file("synth") + " --frames all --out " + out.file(dir) +
                   flag);
    ASSERT_EQ(r.exit_code, 0) << r.output;
    EXPECT_NE(r.output.find("roi_head"), std::string::npos) << r.output;
    r = run_voxeld("eval --gt " + out.file("synth/training/label_2") + " --det " + out.file(dir) + " --classes Car");
    ASSERT_EQ(r.exit_code, 0) << r.output;
  }
  // On a one-stage model the switch is said to change nothing.
  r = run_voxeld("detect --model " + kZooModel + " " + cloud + " --first-stage-only");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("has one stage"), std::string::npos) << r.output;
}

TEST(CliDetect, DamagedCheckpointIsAClearError) {
  testing::TempDir out;
  testing::write_text(out.file("bad.ckpt"), "not a checkpoint");
  testing::write_text(out.file("cloud.bin"), std::string(32, '\0'));
  const RunResult r = run_voxeld("detect --model " + out.file("bad.ckpt") + " " + out.file("cloud.bin"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("bad.ckpt: damaged or not a voxeld checkpoint"), std::string::npos) << r.output;
}

// voxeld export with two --model: one ensemble checkpoint that every command reads as one model (detect here); it
// cannot initialise training, and three models are refused.
TEST(CliExport, TwoModelsAsOneEnsembleCheckpoint) {
  VOXELD_REQUIRE_KITTI();
  testing::TempDir out;
  const std::string zoo = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/";
  const std::string a = zoo + "cpu_default_roi.ckpt", b = zoo + "cpu_real_roi.ckpt", e = out.file("pair.ckpt");
  RunResult r = run_voxeld("export --model " + a + " --model " + b + " --out " + e);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("as float16 (two models)"), std::string::npos) << r.output;
  const std::string t = testing::kitti_dir() + "/training/";
  r = run_voxeld("detect --model " + e + " " + t + "velodyne/000008.bin --calib " + t + "calib/000008.txt --json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto json = nlohmann::json::parse(r.output.substr(0, r.output.find("stages (ms)")));
  EXPECT_FALSE(json["detections"].empty()) << r.output;
  r = run_voxeld("export --model " + a + " --model " + b + " --model " + a + " --out " + out.file("three.ckpt"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("export takes one --model, or two for an ensemble (3 given)"), std::string::npos) << r.output;
  r = run_voxeld("train --config cpu_default_roi --data " + testing::kitti_dir() + ":train --max-frames 2 --init " + e +
                 " --out " + out.file("run"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("pair.ckpt: is an ensemble of 2 models; fine-tune from one of its members"),
            std::string::npos)
      << r.output;
}

// Early stopping: a fine-tuning run validated every epoch stops once its Car moderate 3D AP40 gains less than the
// delta over the patience (here any gain below 100 points after one validation), but not before one-cycle's
// learning rate has fallen below a quarter of its peak (epoch 4 of a cap of 5), with its learning curve; a resume of
// the stopped run trains nothing more.
TEST(CliTrain, EarlyStopEndsARunAtItsPlateauAndAResumeTrainsNoMore) {
  testing::TempDir out;
  RunResult r = run_voxeld("simulate --out " + out.file("synth") + " --frames 12 --seed 33 --no-images");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string train = "train --config cpu_default --init " + kZooModel + " --data " + out.file("synth") +
                            ":train --val " + out.file("synth") + ":val --max-frames 4 --epochs 5 --early-stop 1 " +
                            "--early-stop-delta 100 --set lr=0.0001 --out " + out.file("run");
  r = run_voxeld(train);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("stopped early at epoch 4 of 5"), std::string::npos) << r.output;
  const nlohmann::json epochs = nlohmann::json::parse(text::read_file(out.file("run/epochs.json")));
  ASSERT_EQ(epochs.size(), 4u) << epochs.dump(1);
  EXPECT_GT(epochs[0]["car_moderate"]["3d_ap40"].get<double>(), 0);  // the zoo model detects from the start
  EXPECT_EQ(epochs[3]["samples"].get<long>(), 4 * epochs[0]["samples"].get<long>());
  EXPECT_EQ(text::read_file(out.file("run/validation.png")).substr(1, 3), "PNG");
  EXPECT_FALSE(std::filesystem::exists(out.file("run/epoch_5.ckpt")));
  r = run_voxeld(train + " --resume");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("0 steps"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("stopped early at epoch 4 of 5"), std::string::npos) << r.output;
  EXPECT_EQ(nlohmann::json::parse(text::read_file(out.file("run/epochs.json"))).size(), 4u);
  r = run_voxeld("train --config cpu_default --data " + out.file("synth") + " --early-stop 3 --out " +
                 out.file("run2"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--early-stop needs --val"), std::string::npos) << r.output;
}

TEST(CliTrain, BadArgumentsAreClearErrors) {
  testing::TempDir out;
  RunResult r = run_voxeld("train --config nonsense --data /nonexistent --out " + out.file("run"));
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("config 'nonsense': neither a built-in"), std::string::npos) << r.output;
  r = run_voxeld("train --config cpu_default --set lr=7 --data /nonexistent --out " + out.file("run"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("lr must be in (0, 1)"), std::string::npos) << r.output;
  r = run_voxeld("train --config cpu_default --data /nonexistent/kitti --out " + out.file("run"));
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("/nonexistent/kitti: no such KITTI root"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace voxeld

namespace voxeld {
namespace {

const std::string kTwoStageZooModel = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default_roi.ckpt";

// Issue 12's tools end to end on real frames: hybrid frames on real backgrounds with pasted bank objects, a
// fine-tuning run that pastes bank objects, and pseudo-labels of real scans that train as labels and ignored
// regions.
TEST(CliSimToReal, HybridFramesBankPastingAndPseudoLabelsTrain) {
  VOXELD_REQUIRE_KITTI();
  testing::TempDir out;
  const std::string kitti = testing::kitti_dir();
  RunResult r = run_voxeld("simulate --backgrounds " + kitti + ":val --bank " + kitti + ":train --bank-objects 2 " +
                           "--frames 4 --seed 5 --out " + out.file("hybrid"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("object bank:"), std::string::npos) << r.output;
  const KittiIndex hybrid = KittiIndex::open(out.file("hybrid"));
  ASSERT_EQ(hybrid.image_set("train").size(), 4u);
  const KittiFrame frame = hybrid.load("000000");
  const KittiFrame background = KittiIndex::open(kitti).load("000000");  // the first frame of val.txt
  EXPECT_GT(frame.labels.size(), background.labels.size());
  EXPECT_NE(text::read_file(out.file("hybrid/backgrounds.txt")).find("000000 " + kitti + ":000000"), std::string::npos);

  r = run_voxeld("pseudo-label --model " + kTwoStageZooModel + " --data " + kitti + ":val --out " + out.file("pseudo") +
                 " --positive 0.7 --ignore 0.3");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("pseudo-labelled 9 scans"), std::string::npos) << r.output;
  const std::string labels = text::read_file(out.file("pseudo/training/label_2/000008.txt"));
  EXPECT_NE(labels.find("Car "), std::string::npos) << labels;

  r = run_voxeld("train --config cpu_default_roi --init " + kTwoStageZooModel + " --data " + out.file("hybrid") +
                 " --data " + out.file("pseudo") + " --bank " + kitti + ":train --set aug_bank_objects=3 " +
                 "--epochs 1 --max-frames 3 --out " + out.file("run"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("initialised from"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("object bank: "), std::string::npos) << r.output;
  EXPECT_TRUE(std::filesystem::exists(out.file("run/latest.ckpt")));
}

// Hard negatives end to end: a model's false positives on labelled real frames mined into a tree, which a
// fine-tuning run pastes as background.
TEST(CliSimToReal, MinedNegativesTrainAsBackground) {
  VOXELD_REQUIRE_KITTI();
  testing::TempDir out;
  const std::string kitti = testing::kitti_dir();
  RunResult r = run_voxeld("mine-negatives --model " + kTwoStageZooModel + " --data " + kitti + ":val --out " +
                           out.file("negatives") + " --score 0.3 --clearance 2");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find(" of 9 frames"), std::string::npos) << r.output;
  // Every negative is a result line 2 m or more from each labelled object of its frame.
  const KittiIndex mined = KittiIndex::open(out.file("negatives"));
  const KittiIndex source = KittiIndex::open(kitti);
  size_t negatives = 0;
  for (const std::string& id : mined.image_set("train")) {
    const auto found = read_labels(mined.paths(id).label);
    negatives += found.size();
    for (const KittiObject& n : found) {
      EXPECT_GE(n.score.value_or(0), 0.3);
      for (const KittiObject& l : source.load(id).labels)
        if (!l.is_dontcare()) {
          EXPECT_GT(std::hypot(n.box.x - l.box.x, n.box.z - l.box.z), 2.0) << id;
        }
    }
  }
  ASSERT_GT(negatives, 0u) << "the served model has false positives on real frames";
  r = run_voxeld("train --config cpu_default_roi --init " + kTwoStageZooModel + " --data " + kitti +
                 ":val --negatives " + out.file("negatives") + " --set aug_negative_objects=3 --epochs 1 " +
                 "--max-frames 2 --out " + out.file("run"));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("negative bank: "), std::string::npos) << r.output;
  EXPECT_TRUE(std::filesystem::exists(out.file("run/latest.ckpt")));
  // The key without the trees is a clear error, as is a bad threshold.
  r = run_voxeld("train --config cpu_default_roi --set aug_negative_objects=3 --data " + kitti + " --out " +
                 out.file("run2"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("needs --negatives ROOT[:SPLIT]"), std::string::npos) << r.output;
  r = run_voxeld("mine-negatives --model " + kTwoStageZooModel + " --data " + kitti + " --out " + out.file("n2") +
                 " --score 1.5");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--score must be in [0, 1]"), std::string::npos) << r.output;
}

// Temporal self-training on ten consecutive scans of a real raw drive: the temporal check only demotes confident
// boxes to ignored regions, so the plain run's labels and ignored regions add up to the temporal run's, and no
// more labels go than the flickering count it reports.
TEST(CliSimToReal, TemporalPseudoLabelsDemoteFlickeringBoxesOnARawDrive) {
  const std::string raw = testing::shared_dir() + "/kitti_extra/raw/2011_09_26_drive_0052_sync";
  if (!std::filesystem::is_directory(raw + "/velodyne_points/data"))
    GTEST_SKIP() << "no " << raw << "/velodyne_points/data: the raw drive is absent";
  testing::TempDir out;
  const std::string drive = out.file("drive");
  std::filesystem::create_directories(drive + "/velodyne_points/data");
  std::filesystem::copy_file(raw + "/calib.txt", drive + "/calib.txt");
  for (int i = 7; i < 17; ++i) {
    char name[32];
    std::snprintf(name, sizeof(name), "/%010d.bin", i);
    std::filesystem::copy_file(raw + "/velodyne_points/data" + name, drive + "/velodyne_points/data" + name);
  }
  const auto counts = [](const std::string& output) {
    std::smatch m;
    EXPECT_TRUE(std::regex_search(output, m, std::regex(R"(: (\d+) labels \(score[^,]*, (\d+) ignored regions)")))
        << output;
    return m.size() == 3 ? std::pair<int, int>{std::stoi(m[1]), std::stoi(m[2])} : std::pair<int, int>{-1, -1};
  };
  RunResult plain = run_voxeld("pseudo-label --model " + kTwoStageZooModel + " --data " + drive + " --out " +
                               out.file("plain") + " --positive 0.7 --ignore 0.3");
  ASSERT_EQ(plain.exit_code, 0) << plain.output;
  RunResult temporal = run_voxeld("pseudo-label --model " + kTwoStageZooModel + " --data " + drive + " --out " +
                                  out.file("temporal") + " --positive 0.7 --ignore 0.3 --temporal-window 1");
  ASSERT_EQ(temporal.exit_code, 0) << temporal.output;
  EXPECT_NE(temporal.output.find("registered 10/10 scans"), std::string::npos) << temporal.output;
  const auto [plain_labels, plain_ignored] = counts(plain.output);
  const auto [labels, ignored] = counts(temporal.output);
  std::smatch m;
  ASSERT_TRUE(std::regex_search(temporal.output, m, std::regex(R"((\d+) confident boxes flickered)")))
      << temporal.output;
  const int flickering = std::stoi(m[1]);
  EXPECT_GT(plain_labels, 10) << plain.output;  // parked cars along the drive
  EXPECT_LT(flickering, plain_labels / 2);      // most cars are seen in every neighbour
  EXPECT_EQ(labels + ignored, plain_labels + plain_ignored);
  // A demoted box that projects outside the image is dropped by both runs, hence not an equality.
  EXPECT_LE(labels, plain_labels);
  EXPECT_GE(labels, plain_labels - flickering);
  // The two trees hold the same scans; only label files differ.
  EXPECT_EQ(text::read_file(out.file("plain/sources.txt")), text::read_file(out.file("temporal/sources.txt")));
}

TEST(CliSimToReal, BadArgumentsAreClearErrors) {
  testing::TempDir out;
  const std::string kitti = testing::kitti_dir();
  RunResult r = run_voxeld("simulate --backgrounds /nonexistent/kitti --frames 2 --out " + out.file("h"));
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("/nonexistent/kitti"), std::string::npos) << r.output;
  r = run_voxeld("simulate --backgrounds " + kitti + " --frames 2");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--backgrounds needs --out"), std::string::npos) << r.output;
  r = run_voxeld("simulate --bank " + kitti + " --frames 2 --out " + out.file("h"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--bank needs --backgrounds"), std::string::npos) << r.output;
  r = run_voxeld("simulate --backgrounds " + kitti + " --bank " + kitti + " --bank-objects 0 --out " + out.file("h"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--bank-objects must be positive"), std::string::npos) << r.output;
  r = run_voxeld("simulate --backgrounds " + kitti + " --compare-to " + kitti + " --out " + out.file("h"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("do not combine"), std::string::npos) << r.output;
  if (testing::has_kitti()) {
    r = run_voxeld("simulate --backgrounds " + kitti + ":nosuchsplit --frames 2 --out " + out.file("h"));
    EXPECT_NE(r.exit_code, 0);
    EXPECT_NE(r.output.find("nosuchsplit.txt: no such split"), std::string::npos) << r.output;
    r = run_voxeld("train --config cpu_default_roi --set aug_bank_objects=3 --data " + kitti + " --out " +
                   out.file("run"));
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_NE(r.output.find("needs --bank ROOT[:SPLIT]"), std::string::npos) << r.output;
    r = run_voxeld("train --config cpu_default_roi --set aug_bank_objects=3 --bank /nonexistent/bank --data " + kitti +
                   ":val --out " + out.file("run3"));
    EXPECT_NE(r.exit_code, 0);
    EXPECT_NE(r.output.find("/nonexistent/bank: no such KITTI root"), std::string::npos) << r.output;
    r = run_voxeld("train --config cpu_default_roi --init " + kZooModel + " --data " + kitti +
                   " --max-frames 1 --out " + out.file("run2"));
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_NE(r.output.find("cpu_default.ckpt: its weights do not fit the config 'cpu_default_roi'"), std::string::npos)
        << r.output;
  }
  r = run_voxeld("train --config cpu_default_roi --set aug_bank_objects=99 --data /nonexistent --out " +
                 out.file("run"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("aug_bank_objects must be in [0, 50]"), std::string::npos) << r.output;
  r = run_voxeld("pseudo-label --model " + kTwoStageZooModel + " --data " + kitti + " --out " + out.file("p") +
                 " --positive 0.5 --ignore 0.8");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("need 0 <= --ignore <= --positive <= 1"), std::string::npos) << r.output;
  r = run_voxeld("pseudo-label --model " + kTwoStageZooModel + " --data " + kitti + " --out " + out.file("p") +
                 " --temporal-window 1");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--temporal-window needs a raw drive"), std::string::npos) << r.output;
  r = run_voxeld("pseudo-label --model " + kTwoStageZooModel + " --data /nonexistent/drive --out " + out.file("p"));
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("/nonexistent/drive"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace voxeld
