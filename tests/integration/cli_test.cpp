// Black-box tests of the voxeld binary: what a user typing the README's commands sees.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <filesystem>

#include "common/text.h"
#include "kitti/dataset.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

struct RunResult {
  int exit_code;
  std::string output;  // stdout and stderr together
};

RunResult run_voxeld(const std::string& args) {
  const std::string command = std::string(VOXELD_BINARY) + " " + args + " 2>&1";
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return {-1, "popen failed"};
  std::string output;
  std::array<char, 4096> buffer{};
  size_t n;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0) output.append(buffer.data(), n);
  const int status = pclose(pipe);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, output};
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
