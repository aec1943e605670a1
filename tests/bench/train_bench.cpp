// Training throughput on this machine, through the real `voxeld train`: the served network (cpu_real_roi, from
// its committed weights) on the 18 real-val frames (kitti val and kitti_extra) and
// SynthKITTI objects ray cast into real scans (hybrid frames), with the real object bank, batch 2 as the config
// trains. In one run and on the same frames: the reference path (--reference, the autograd modules) and the fused
// training kernels, in one process of 2 threads, then the fused kernels as 2 ranks of 1 thread (the same global
// batch). Prints each run's samples/s over its step loop and where its step time goes, and ends with the line
// `train: reference R samples/s, fast F samples/s, xK`. VOXELD_BENCH_TRAIN_HYBRID (hybrid frames, default 16) and
// VOXELD_BENCH_TRAIN_EPOCHS (default 1).
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <regex>
#include <string>

#include "support/test_support.h"

namespace {

std::string run(const std::string& args) {
  const voxeld::testing::RunResult r = voxeld::testing::run_command(VOXELD_BINARY, args);
  if (r.exit_code != 0) {
    std::fprintf(stderr, "train bench: 'voxeld %s' failed:\n%s\n", args.c_str(), r.output.c_str());
    std::exit(1);
  }
  return r.output;
}

std::string find_text(const std::string& text, const std::string& pattern) {
  std::smatch m;
  if (!std::regex_search(text, m, std::regex(pattern))) {
    std::fprintf(stderr, "train bench: no '%s' in:\n%s\n", pattern.c_str(), text.c_str());
    std::exit(1);
  }
  return m[1];
}

double find(const std::string& text, const std::string& pattern) {
  return std::stod(find_text(text, pattern));
}

int env_int(const char* name, int fallback) {
  return std::getenv(name) ? std::atoi(std::getenv(name)) : fallback;
}

}  // namespace

int main() {
  const std::string shared = voxeld::testing::shared_dir();
  if (!std::filesystem::is_directory(shared + "/kitti/training/velodyne") ||
      !std::filesystem::is_directory(shared + "/kitti_extra/training/velodyne")) {
    std::printf("train bench: skipped, no real KITTI frames under %s (kitti, kitti_extra)\n", shared.c_str());
    return 0;
  }
  const int hybrid = env_int("VOXELD_BENCH_TRAIN_HYBRID", 16);
  const int epochs = env_int("VOXELD_BENCH_TRAIN_EPOCHS", 1);
  voxeld::testing::TempDir dir;
  run("simulate --backgrounds " + shared + "/kitti:train --out " + dir.file("hybrid") + " --frames " +
      std::to_string(hybrid) + " --seed 11 --no-images");
  const std::string model = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_real_roi.ckpt";
  const std::string common = "train --config cpu_real_roi --init " + model + " --data " + shared + "/kitti:val " +
                             shared + "/kitti_extra:all " + dir.file("hybrid") + ":all --bank " + shared +
                             "/kitti:train --set aug_negative_objects=0 --epochs " + std::to_string(epochs) +
                             " --seed 1 --checkpoint-minutes 600";  // no mined negatives here: the bank's pastes only
  std::printf(
      "training cpu_real_roi from its committed weights on 18 real-val and %d hybrid frames, %d epoch(s), "
      "global batch 2\n",
      hybrid, epochs);
  struct Run {
    const char* name;
    std::string args;
    double rate = 0;
    std::string phases;
  } runs[] = {{"reference, 1 process x 2 threads", " --reference --batch-size 2 --threads 2", 0, ""},
              {"fast, 1 process x 2 threads", " --batch-size 2 --threads 2", 0, ""},
              {"fast, 2 ranks x 1 thread", " --batch-size 1 --threads 1 --local-ranks 2", 0, ""}};
  int index = 0;
  for (Run& r : runs) {
    const std::string out = run(common + r.args + " --out " + dir.file("run" + std::to_string(index++)));
    r.rate = find(out, R"(\d+ steps, (\d+\.\d+) samples/s)");
    r.phases = find_text(out, R"(step time \(ms a step\): ([^\n]*))");
    std::printf("%-34s %8.3f samples/s   %s\n", r.name, r.rate, r.phases.c_str());
    std::fflush(stdout);
  }
  const double reference = runs[0].rate, fast = std::max(runs[1].rate, runs[2].rate);
  std::printf("fast 2 ranks / fast 1 process: x%.2f\n", runs[2].rate / runs[1].rate);
  std::printf("train: reference %.3f samples/s, fast %.3f samples/s, x%.2f\n", reference, fast, fast / reference);
  return 0;
}
