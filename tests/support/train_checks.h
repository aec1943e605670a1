// The training checks the unit tests run short and the benchmarks run long (tests/bench/long_checks.cpp): the
// same code, `steps` apart.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "net/trainer.h"
#include "sim/synth_kitti.h"
#include "support/test_support.h"

namespace voxeld::testing {

// The first steps of a 50-step run of `voxeld train`'s loop (its learning-rate schedule, where the bars were set)
// on 4 SynthKITTI frames (batch 2) from the same start (the committed cpu_default_roi, as the served recipe starts)
// and seed, through the reference and through the fused path: each step's loss, path by path. steps: 50, or 11
// (the run cancelled at its progress report of step 10 stops after the next step).
inline std::vector<std::vector<double>> step_losses_both_paths(int steps, bool float64) {
  TempDir dir;
  sim::SynthOptions synth;
  synth.out_dir = dir.file("synth");
  synth.frames = 4;
  synth.seed = 3;
  synth.images = false;
  sim::write_dataset(synth);
  std::vector<std::vector<double>> losses;
  for (const bool reference : {true, false}) {
    TrainOptions o;
    o.config = load_config("cpu_default_roi");
    o.config.epochs = 25;
    o.config.batch_size = 2;
    o.train = {{dir.file("synth"), "all", 0}};
    o.out_dir = dir.file(reference ? "reference" : "fused");
    o.seed = 11;
    o.checkpoint_minutes = 600;
    o.reference = reference;
    o.float64 = float64;
    o.init = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default_roi.ckpt";
    std::atomic<bool> stop{false};
    if (steps < 50) {
      o.cancel = &stop;
      o.on_progress = [&](const TrainProgress& p) { stop = stop || p.step >= steps - 1; };
    }
    losses.push_back(train_detector(o).step_losses);
  }
  return losses;
}

// The bars (see the tests that call these): in float64 every step within 1e-3 of the reference, the loss falling,
// and the paths not the same to the last bit; in float32 the first 5 steps within 5e-3 and the mean within 1%.
inline void expect_float64_paths_agree(const std::vector<std::vector<double>>& losses, size_t steps) {
  ASSERT_EQ(losses.size(), 2u);
  ASSERT_EQ(losses[0].size(), steps);
  ASSERT_EQ(losses[1].size(), steps);
  double worst = 0;
  for (size_t s = 0; s < steps; ++s) {
    EXPECT_NEAR(losses[1][s], losses[0][s], 1e-3) << "step " << s + 1;
    worst = std::max(worst, std::abs(losses[1][s] - losses[0][s]));
  }
  EXPECT_LT(losses[0][steps - 1], losses[0][0]);
  EXPECT_GT(worst, 0.0);
  std::printf("%zu steps in float64: loss %.4f -> %.4f; every step within %.2e of the reference (bar 1e-3)\n", steps,
              losses[0][0], losses[0][steps - 1], worst);
}

inline void expect_float32_paths_agree(const std::vector<std::vector<double>>& losses, size_t steps) {
  ASSERT_EQ(losses.size(), 2u);
  ASSERT_EQ(losses[0].size(), steps);
  ASSERT_EQ(losses[1].size(), steps);
  double worst = 0, mean_reference = 0, mean_fused = 0;
  for (size_t s = 0; s < steps; ++s) {
    if (s < 5) {
      EXPECT_NEAR(losses[1][s], losses[0][s], 5e-3) << "step " << s + 1;
      worst = std::max(worst, std::abs(losses[1][s] - losses[0][s]));
    }
    mean_reference += losses[0][s] / static_cast<double>(steps);
    mean_fused += losses[1][s] / static_cast<double>(steps);
  }
  EXPECT_NEAR(mean_fused, mean_reference, 0.01 * mean_reference);
  std::printf(
      "%zu steps: loss %.4f -> %.4f; steps 1-5 within %.2e of the reference; mean loss %.4f (reference %.4f, "
      "ratio %.4f)\n",
      steps, losses[0][0], losses[0][steps - 1], worst, mean_fused, mean_reference, mean_fused / mean_reference);
}

}  // namespace voxeld::testing
