#include <chrono>
#include <cstdio>

#include "cli/commands.h"
#include "common/error.h"
#include "kitti/dataset.h"
#include "sim/hybrid.h"
#include "sim/realism.h"
#include "sim/synth_kitti.h"

namespace voxeld::cli {

namespace {

// "simulate: 120/3000 frames, 11.2 frames/s, ETA 4m17s", rewritten in place on a terminal.
class Progress {
 public:
  explicit Progress(const char* what) : what_(what), start_(std::chrono::steady_clock::now()) {}
  void operator()(int done, int total) {
    const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
    if (done != total && elapsed - last_ < 1.0) return;
    last_ = elapsed;
    const double rate = done / std::max(elapsed, 1e-9);
    const int eta = static_cast<int>((total - done) / std::max(rate, 1e-9));
    std::fprintf(stderr, "\r%s: %d/%d frames, %.1f frames/s, ETA %dm%02ds   %s", what_, done, total, rate, eta / 60,
                 eta % 60, done == total ? "\n" : "");
    std::fflush(stderr);
  }

 private:
  const char* what_;
  std::chrono::steady_clock::time_point start_;
  double last_ = -1;
};

}  // namespace

int run_simulate(const SimulateArgs& args) {
  if (args.seed < 0) throw invalid_input("--seed must be non-negative");
  if (!args.backgrounds.empty()) {
    if (args.road_turn_degrees != 0)
      throw invalid_input("simulate: --road-turn and --backgrounds do not combine (a real scan's road is its own)");
    if (!args.compare_to.empty()) throw invalid_input("simulate: --backgrounds and --compare-to do not combine");
    if (args.out_dir.empty()) throw invalid_input("simulate --backgrounds needs --out DIR");
    if (!args.bank.empty() && args.bank_objects <= 0)
      throw invalid_input("simulate: --bank-objects must be positive with --bank, got " +
                          std::to_string(args.bank_objects));
    sim::HybridDatasetOptions options;
    const RootSpec bg = parse_root_spec(args.backgrounds, "");
    options.backgrounds_root = bg.root, options.backgrounds_split = bg.split;
    if (!args.bank.empty()) {
      const RootSpec bank = parse_root_spec(args.bank, "train");
      options.bank_root = bank.root, options.bank_split = bank.split;
      options.frame.bank_objects = args.bank_objects;
    }
    options.out_dir = args.out_dir;
    options.frames = args.frames;
    options.seed = static_cast<uint64_t>(args.seed);
    Progress progress("simulate");
    const auto start = std::chrono::steady_clock::now();
    sim::write_hybrid_dataset(options, std::ref(progress));
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    std::printf("wrote %d hybrid frames on %s to %s in %.1f s\n", args.frames, args.backgrounds.c_str(),
                args.out_dir.c_str(), seconds);
    return 0;
  }
  if (!args.bank.empty()) throw invalid_input("simulate: --bank needs --backgrounds ROOT[:SPLIT]");
  if (args.road_turn_degrees != 0 && !args.compare_to.empty())
    throw invalid_input(
        "simulate: --road-turn applies to the frames written with --out, not to --compare-to's "
        "default scenes");
  if (args.out_dir.empty() && args.compare_to.empty())
    throw invalid_input("simulate needs --out DIR or --compare-to ROOT");
  if (args.frames <= 0) throw invalid_input("--frames must be positive, got " + std::to_string(args.frames));
  const auto start = std::chrono::steady_clock::now();
  if (!args.out_dir.empty()) {
    sim::SynthOptions options;
    options.out_dir = args.out_dir;
    options.frames = args.frames;
    options.seed = static_cast<uint64_t>(args.seed);
    options.images = !args.no_images;
    options.val_fraction = args.val_fraction;
    options.scene.road_turn = args.road_turn_degrees * M_PI / 180.0;
    Progress progress("simulate");
    sim::write_dataset(options, std::ref(progress));
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    std::printf("wrote %d frames to %s in %.1f s (%.1f frames/s)\n", args.frames, args.out_dir.c_str(), seconds,
                args.frames / seconds);
  }
  if (!args.compare_to.empty()) {
    const KittiIndex real_index = KittiIndex::open(args.compare_to);
    sim::CloudStats real, synthetic;
    for (const std::string& id : real_index.frame_ids()) {
      const KittiFrame frame = real_index.load(id);
      if (!frame.calib) throw not_found(args.compare_to + ": frame " + id + " has no calibration");
      real.add_frame(frame.points, frame.labels, *frame.calib);
    }
    // Synthetic frames: those just written, or the same seed generated in memory.
    std::vector<sim::SynthFrame> frames(static_cast<size_t>(args.frames));
    Progress progress("compare");
    int done = 0;
#pragma omp parallel for schedule(dynamic, 1)
    for (int i = 0; i < args.frames; ++i) {
      frames[static_cast<size_t>(i)] = sim::generate_frame(static_cast<uint64_t>(args.seed), i, false);
#pragma omp critical
      progress(++done, args.frames);
    }
    for (const sim::SynthFrame& f : frames) {
      // Labels go through the text format, as a reader of the written files would see them.
      synthetic.add_frame(f.points, parse_labels(format_labels(f.labels), "synthetic"), sim::kitti_calibration());
    }
    std::printf("real KITTI (%s) vs SynthKITTI (seed %lld)\n", args.compare_to.c_str(), args.seed);
    std::printf("%s", sim::compare_stats(real, synthetic).c_str());
  }
  return 0;
}

}  // namespace voxeld::cli
