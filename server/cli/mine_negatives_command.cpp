#include <cstdio>
#include <filesystem>

#include "cli/commands.h"
#include "common/error.h"
#include "common/text.h"
#include "detector/results.h"
#include "detector/sample.h"
#include "kitti/dataset.h"
#include "net/detector.h"
#include "sim/synth_kitti.h"

namespace fs = std::filesystem;

namespace voxeld::cli {

int run_mine_negatives(const MineNegativesArgs& args) {
  if (!(args.score >= 0 && args.score <= 1))
    throw invalid_input("mine-negatives: --score must be in [0, 1], got " + std::to_string(args.score));
  if (!(args.clearance >= 0))
    throw invalid_input("mine-negatives: --clearance must be >= 0 metres, got " + std::to_string(args.clearance));
  if (args.out_dir.empty()) throw invalid_input("mine-negatives needs --out DIR");
  const RootSpec r = parse_root_spec(args.data, "");
  const KittiIndex index = KittiIndex::open(r.root);
  const std::vector<std::string> ids = index.split_frames(r.split);
  if (ids.empty()) throw not_found(args.data + ": no frames");
  set_compute_threads(args.threads);
  auto detector = Detector::load(args.model);
  DetectOptions options;
  options.score_threshold = args.score;
  const fs::path training = fs::path(args.out_dir) / "training";
  sim::make_tree_dirs(args.out_dir, {"velodyne", "label_2", "calib"});
  std::string list, sources;
  size_t negatives = 0, frames_with = 0;
  for (size_t i = 0; i < ids.size(); ++i) {
    const KittiFramePaths p = index.paths(ids[i]);
    const KittiFrame frame = index.load(ids[i]);
    if (!frame.calib) throw not_found(r.root + ": frame " + ids[i] + " has no calibration");
    if (p.label.empty()) throw not_found(r.root + ": frame " + ids[i] + " has no labels to mine against");
    const ImageSize image = frame.image_size.value_or(kKittiImageSize);
    const PointCloud points = crop_points(frame.points, frame.calib, frame.image_size, detector->config());
    const auto found = false_positives(detector->detect(points, nullptr, options), frame.labels, *frame.calib, image,
                                       args.score, args.clearance);
    negatives += found.size();
    frames_with += found.empty() ? 0 : 1;
    // The frame under its own id, so that a negative names where it came from.
    fs::copy_file(p.velodyne, training / "velodyne" / (ids[i] + ".bin"), fs::copy_options::overwrite_existing);
    fs::copy_file(p.calib, training / "calib" / (ids[i] + ".txt"), fs::copy_options::overwrite_existing);
    write_results((training / "label_2" / (ids[i] + ".txt")).string(), found);
    list += ids[i] + "\n";
    sources += ids[i] + " " + r.root + ":" + ids[i] + "\n";
    std::fprintf(stderr, "\rmine-negatives: %zu/%zu frames, %zu negatives   ", i + 1, ids.size(), negatives);
  }
  std::fprintf(stderr, "\n");
  text::write_file_atomic((fs::path(args.out_dir) / "ImageSets" / "train.txt").string(), list);
  text::write_file_atomic((fs::path(args.out_dir) / "sources.txt").string(), sources);
  std::printf("mined %zu negatives (score >= %.2f, %.1f m from every label) in %zu of %zu frames into %s\n", negatives,
              args.score, args.clearance, frames_with, ids.size(), args.out_dir.c_str());
  return 0;
}

}  // namespace voxeld::cli
