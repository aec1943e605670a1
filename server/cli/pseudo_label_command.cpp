#include <cstdio>
#include <filesystem>

#include "cli/commands.h"
#include "common/error.h"
#include "common/text.h"
#include "detector/results.h"
#include "detector/sample.h"
#include "kitti/dataset.h"
#include "net/detector.h"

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
  if (args.out_dir.empty()) throw invalid_input("pseudo-label needs --out DIR");
  const std::vector<Scan> scans = scans_of(args.data);
  set_compute_threads(args.threads);
  auto detector = Detector::load(args.model);
  DetectOptions options;
  options.score_threshold = args.ignore;  // everything that may become a label or an ignored region
  const fs::path training = fs::path(args.out_dir) / "training";
  std::error_code ec;
  for (const char* sub : {"velodyne", "label_2", "calib"}) {
    fs::create_directories(training / sub, ec);
    if (ec) throw io_error((training / sub).string() + ": cannot create directory: " + ec.message());
  }
  fs::create_directories(fs::path(args.out_dir) / "ImageSets", ec);
  std::string list, sources;
  int labels = 0, ignored = 0;
  for (size_t i = 0; i < scans.size(); ++i) {
    const Scan& s = scans[i];
    const PointCloud cloud = read_kitti_bin(s.velodyne);
    const PointCloud points = crop_points(cloud, s.calib, s.image, detector->config());
    const auto dets = detector->detect(points, nullptr, options);
    const auto objects = pseudo_labels(dets, s.calib, s.image.value_or(kKittiImageSize), args.positive, args.ignore);
    for (const KittiObject& o : objects) (o.is_dontcare() ? ignored : labels) += 1;
    char id[32];
    std::snprintf(id, sizeof(id), "%06zu", i);
    fs::copy_file(s.velodyne, training / "velodyne" / (std::string(id) + ".bin"), fs::copy_options::overwrite_existing);
    write_labels((training / "label_2" / (std::string(id) + ".txt")).string(), objects);
    text::write_file_atomic((training / "calib" / (std::string(id) + ".txt")).string(), format_calibration(s.calib));
    list += std::string(id) + "\n";
    sources += std::string(id) + " " + s.source + "\n";
    std::fprintf(stderr, "\rpseudo-label: %zu/%zu scans, %d labels, %d ignored regions   ", i + 1, scans.size(), labels,
                 ignored);
  }
  std::fprintf(stderr, "\n");
  text::write_file_atomic((fs::path(args.out_dir) / "ImageSets" / "train.txt").string(), list);
  text::write_file_atomic((fs::path(args.out_dir) / "sources.txt").string(), sources);
  std::printf("pseudo-labelled %zu scans into %s: %d labels (score >= %.2f), %d ignored regions (>= %.2f)\n",
              scans.size(), args.out_dir.c_str(), labels, args.positive, ignored, args.ignore);
  return 0;
}

}  // namespace voxeld::cli
