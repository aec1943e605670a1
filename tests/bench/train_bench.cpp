// Data-parallel training on this machine: training samples a second of 1 process x 2 threads at batch 2 against
// 2 ranks x 1 thread at batch 1 each (the same global batch, the same steps), through the real `voxeld train`
// (cpu_default_roi on SynthKITTI frames). Prints each run's samples/s over its step loop, the ratio, the share of
// rank 0's step time spent in collectives (all-reduces, waiting for the other rank included) and the gradient
// bytes all-reduced a step. VOXELD_BENCH_TRAIN_FRAMES (default 16) and VOXELD_BENCH_TRAIN_EPOCHS (default 2).
#include <array>
#include <cstdio>
#include <cstdlib>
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

double find(const std::string& text, const std::string& pattern) {
  std::smatch m;
  if (!std::regex_search(text, m, std::regex(pattern))) {
    std::fprintf(stderr, "train bench: no '%s' in:\n%s\n", pattern.c_str(), text.c_str());
    std::exit(1);
  }
  return std::stod(m[1]);
}

}  // namespace

int main() {
  const int frames =
      std::getenv("VOXELD_BENCH_TRAIN_FRAMES") ? std::atoi(std::getenv("VOXELD_BENCH_TRAIN_FRAMES")) : 16;
  const int epochs = std::getenv("VOXELD_BENCH_TRAIN_EPOCHS") ? std::atoi(std::getenv("VOXELD_BENCH_TRAIN_EPOCHS")) : 2;
  voxeld::testing::TempDir dir;
  run("simulate --out " + dir.file("synth") + " --frames " + std::to_string(frames) + " --seed 1 --no-images");
  const std::string common = "train --config cpu_default_roi --data " + dir.file("synth") + ":all --epochs " +
                             std::to_string(epochs) + " --seed 1 --checkpoint-minutes 600";
  std::printf("training cpu_default_roi on %d SynthKITTI frames, %d epochs, global batch 2\n", frames, epochs);
  const std::string one = run(common + " --batch-size 2 --threads 2 --out " + dir.file("one"));
  const double one_rate = find(one, R"(\d+ steps, (\d+\.\d+) samples/s)");
  const std::string two = run(common + " --batch-size 1 --threads 1 --local-ranks 2 --out " + dir.file("two"));
  const double two_rate = find(two, R"(\d+ steps, (\d+\.\d+) samples/s)");
  const double share = find(two, R"(collectives (\d+\.\d+)% of rank 0's step time)");
  const double bytes = find(two, R"((\d+) gradient bytes all-reduced a step)");
  std::printf("%-28s %12s\n", "run", "samples/s");
  std::printf("%-28s %12.3f\n", "1 process x 2 threads", one_rate);
  std::printf("%-28s %12.3f\n", "2 ranks x 1 thread", two_rate);
  std::printf("2 ranks / 1 process: x%.2f\n", two_rate / one_rate);
  std::printf("collectives: %.1f%% of rank 0's step time; %.0f gradient bytes (%.2f MiB) all-reduced a step\n", share,
              bytes, bytes / (1024.0 * 1024.0));
  return 0;
}
