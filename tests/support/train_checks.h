// The training checks the unit tests run short and the benchmarks run long (tests/bench/long_checks.cpp): the
// same code, `steps` apart.
#pragma once

#include <atomic>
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

}  // namespace voxeld::testing
