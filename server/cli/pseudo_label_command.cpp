#include <cstdio>
#include <filesystem>

#include "cli/commands.h"
#include "common/error.h"
#include "common/text.h"
#include "detector/results.h"
#include "detector/sample.h"
#include "geometry/registration.h"
#include "kitti/dataset.h"
#include "net/detector.h"
#include "sim/synth_kitti.h"

namespace fs = std::filesystem;

namespace voxeld::cli {

namespace {

// One scan to label: its cloud file and calibration.
struct Scan {
  std::string source;  // "ROOT:ID" or the raw file
  std::string velodyne;
  Calibration calib;
  std::optional<ImageSize> image;
};

// A raw drive directory (velodyne_points/data/*.bin beside calib.txt in the object benchmark's format) or a KITTI
// tree's split.
std::vector<Scan> scans_of(const std::string& spec) {
  std::vector<Scan> scans;
  const fs::path raw_dir = fs::path(spec) / "velodyne_points" / "data";
  if (fs::is_directory(raw_dir)) {
    const fs::path calib_path = fs::path(spec) / "calib.txt";
    if (!fs::exists(calib_path))
      throw not_found(calib_path.string() + ": a raw drive needs calib.txt beside velodyne_points");
    const Calibration calib = read_calibration(calib_path.string());
    std::vector<fs::path> files;
    for (const auto& e : fs::directory_iterator(raw_dir))
      if (e.path().extension() == ".bin") files.push_back(e.path());
    std::sort(files.begin(), files.end());
    for (const fs::path& f : files) scans.push_back({f.string(), f.string(), calib, std::nullopt});
    if (scans.empty()) throw not_found(raw_dir.string() + ": no .bin scans");
    return scans;
  }
  const RootSpec r = parse_root_spec(spec, "");
  const KittiIndex index = KittiIndex::open(r.root);
  for (const std::string& id : index.split_frames(r.split)) {
    const KittiFramePaths p = index.paths(id);
    if (p.calib.empty()) throw not_found(r.root + ": frame " + id + " has no calibration");
    std::optional<ImageSize> image;
    if (!p.image.empty()) image = read_png_size(p.image);
    scans.push_back({r.root + ":" + id, p.velodyne, read_calibration(p.calib), image});
  }
  return scans;
}

}  // namespace

int run_pseudo_label(const PseudoLabelArgs& args) {
  if (!(args.ignore >= 0 && args.ignore <= args.positive && args.positive <= 1)) {
    throw invalid_input("pseudo-label: need 0 <= --ignore <= --positive <= 1, got --ignore " +
                        std::to_string(args.ignore) + " --positive " + std::to_string(args.positive));
  }
  if (args.temporal_window < 0)
    throw invalid_input("pseudo-label: --temporal-window must be >= 0, got " + std::to_string(args.temporal_window));
  if (args.out_dir.empty()) throw invalid_input("pseudo-label needs --out DIR");
  const bool temporal = args.temporal_window > 0;
  if (temporal && !fs::is_directory(fs::path(args.data) / "velodyne_points" / "data")) {
    throw invalid_input(
        "pseudo-label: --temporal-window needs a raw drive (velodyne_points/data/ of consecutive "
        "scans); " +
        args.data + " is not one");
  }
  const std::vector<Scan> scans = scans_of(args.data);
  set_compute_threads(args.threads);
  auto detector = Detector::load(args.model);
  DetectOptions options;
  options.score_threshold = args.ignore;  // everything that may become a label or an ignored region
  const fs::path training = fs::path(args.out_dir) / "training";
  sim::make_tree_dirs(args.out_dir, {"velodyne", "label_2", "calib"});
  // Every scan's detections first: the temporal check reads a scan's neighbours.
  std::vector<std::vector<Detection>> detections;
  std::vector<PointCloud> clouds;
  for (size_t i = 0; i < scans.size(); ++i) {
    const Scan& s = scans[i];
    const PointCloud cloud = read_kitti_bin(s.velodyne);
    detections.push_back(detector->detect(crop_points(cloud, s.calib, s.image, detector->config()), nullptr, options));
    if (temporal) clouds.push_back(cloud);
    std::fprintf(stderr, "\rpseudo-label: detected %zu/%zu scans   ", i + 1, scans.size());
  }
  std::fprintf(stderr, "\n");
  std::vector<std::vector<KittiObject>> objects;
  int flickering = 0;
  if (temporal) {
    // The ego-motion between consecutive scans (PCL's ICP), then each confident box checked against its
    // neighbours' boxes moved into its scan's frame.
    const std::vector<Eigen::Isometry3d> poses =
        sequence_poses(clouds, RegistrationOptions{}, [&](size_t i, const Eigen::Isometry3d& pose) {
          std::fprintf(stderr, "\rpseudo-label: registered %zu/%zu scans, %.1f m from the first   ", i + 1,
                       clouds.size(), pose.translation().norm());
        });
    std::fprintf(stderr, "\n");
    TemporalCheck check;
    check.window = args.temporal_window;
    check.match_distance = args.match_distance;
    // A raw drive's scans share one calibration, and the object benchmark's image size.
    objects = temporal_pseudo_labels(detections, poses, scans.front().calib, kKittiImageSize, args.positive,
                                     args.ignore, check, &flickering);
  } else {
    for (size_t i = 0; i < scans.size(); ++i) {
      objects.push_back(pseudo_labels(detections[i], scans[i].calib, scans[i].image.value_or(kKittiImageSize),
                                      args.positive, args.ignore));
    }
  }
  std::string list, sources;
  int labels = 0, ignored = 0;
  for (size_t i = 0; i < scans.size(); ++i) {
    const Scan& s = scans[i];
    for (const KittiObject& o : objects[i]) (o.is_dontcare() ? ignored : labels) += 1;
    char id[32];
    std::snprintf(id, sizeof(id), "%06zu", i);
    fs::copy_file(s.velodyne, training / "velodyne" / (std::string(id) + ".bin"), fs::copy_options::overwrite_existing);
    write_labels((training / "label_2" / (std::string(id) + ".txt")).string(), objects[i]);
    text::write_file_atomic((training / "calib" / (std::string(id) + ".txt")).string(), format_calibration(s.calib));
    list += std::string(id) + "\n";
    sources += std::string(id) + " " + s.source + "\n";
  }
  text::write_file_atomic((fs::path(args.out_dir) / "ImageSets" / "train.txt").string(), list);
  text::write_file_atomic((fs::path(args.out_dir) / "sources.txt").string(), sources);
  std::printf("pseudo-labelled %zu scans into %s: %d labels (score >= %.2f), %d ignored regions (>= %.2f)",
              scans.size(), args.out_dir.c_str(), labels, args.positive, ignored, args.ignore);
  if (temporal)
    std::printf("; %d confident boxes flickered (not seen within %.1f m in every scan %d either side)", flickering,
                args.match_distance, args.temporal_window);
  std::printf("\n");
  return 0;
}

}  // namespace voxeld::cli
