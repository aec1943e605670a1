#include "cli/track_command.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <set>

#include "cli/job_progress.h"
#include "common/error.h"
#include "detector/results.h"
#include "detector/sample.h"
#include "geometry/registration.h"
#include "http/server.h"
#include "kitti/dataset.h"
#include "kitti/tracking_label.h"
#include "net/detector.h"

namespace fs = std::filesystem;

namespace voxeld::cli {
namespace {

struct Scan {
  int frame = 0;
  std::string path;
};

std::vector<Scan> sequence_scans(const fs::path& dir) {
  std::vector<Scan> scans;
  for (const auto& e : fs::directory_iterator(dir)) {
    const std::string stem = e.path().stem().string();
    if (e.path().extension() != ".bin" || stem.empty() ||
        !std::all_of(stem.begin(), stem.end(), [](char c) { return std::isdigit(static_cast<unsigned char>(c)); }))
      continue;
    scans.push_back({std::stoi(stem), e.path().string()});
  }
  std::sort(scans.begin(), scans.end(), [](const Scan& a, const Scan& b) { return a.frame < b.frame; });
  return scans;
}

std::vector<std::string> all_sequences(const fs::path& velodyne) {
  std::vector<std::string> out;
  if (!fs::is_directory(velodyne)) throw not_found("no scans: " + velodyne.string() + " is not a directory");
  for (const auto& e : fs::directory_iterator(velodyne))
    if (e.is_directory()) out.push_back(e.path().filename().string());
  std::sort(out.begin(), out.end());
  if (out.empty()) throw not_found("no sequences (SSSS/ directories) in " + velodyne.string());
  return out;
}

// The image size of a sequence from its first picture's header (KITTI's where there is none).
ImageSize sequence_image_size(const fs::path& image_dir) {
  std::error_code ec;
  if (fs::is_directory(image_dir, ec)) {
    for (const auto& e : fs::directory_iterator(image_dir, ec)) {
      if (e.path().extension() == ".png") return read_png_size(e.path().string());
    }
  }
  return kKittiImageSize;
}

}  // namespace

int run_track(const TrackArgs& args) {
  if (!(args.frame_rate > 0)) throw invalid_input("track: --frame-rate must be > 0");
  args.tracker.validate();
  const std::string model = args.model.empty() ? http::default_model_path() : args.model;
  set_compute_threads(args.threads);
  auto detector = Detector::load(model);
  DetectOptions options;
  options.score_threshold = args.score_threshold;
  const fs::path split = fs::path(args.data_root) / args.split;
  const std::vector<std::string> sequences =
      args.sequences.empty() ? all_sequences(split / "velodyne") : args.sequences;
  std::error_code ec;
  fs::create_directories(args.out_dir, ec);
  if (ec) throw io_error(args.out_dir + ": cannot create directory");
  install_stop_handler();
  const auto start = std::chrono::steady_clock::now();
  double detect_ms = 0, track_ms = 0;
  long scans_done = 0, tracks_written = 0;
  for (size_t s = 0; s < sequences.size(); ++s) {
    const std::string& name = sequences[s];
    const std::vector<Scan> scans = sequence_scans(split / "velodyne" / name);
    if (scans.empty()) throw not_found(name + ": no NNNNNN.bin scans in " + (split / "velodyne" / name).string());
    const Calibration calib = read_calibration((split / "calib" / (name + ".txt")).string());
    const ImageSize image = sequence_image_size(split / "image_02" / name);
    Tracker tracker(args.tracker);
    std::vector<TrackedObject> lines;
    Eigen::Isometry3d pose = Eigen::Isometry3d::Identity(), step = Eigen::Isometry3d::Identity();
    PointCloud previous;
    std::set<int> ids;
    for (size_t i = 0; i < scans.size(); ++i) {
      if (stop_requested()) {
        std::fprintf(stderr, "\ntrack: stopped on request in sequence %s\n", name.c_str());
        return kExitCancelled;
      }
      const PointCloud cloud = read_point_cloud(scans[i].path);
      if (args.ego_motion == "icp" && i > 0) {
        try {  // a scan ICP cannot register keeps the last step (the vehicle moves on as it did)
          const ScanRegistration r = register_scans(previous, cloud, step);
          if (r.converged) step = r.motion;
        } catch (const Error& e) {
          std::fprintf(stderr, "\ntrack: %s scan %d: %s; the last step is kept\n", name.c_str(), scans[i].frame,
                       e.what());
        }
        pose = pose * step;
      }
      const auto t0 = std::chrono::steady_clock::now();
      const std::vector<Detection> dets =
          detector->detect(crop_points(cloud, calib, image, detector->config()), nullptr, options);
      const auto t1 = std::chrono::steady_clock::now();
      const std::vector<TrackedDetection> tracked =
          tracker.update(dets, scans[i].frame / args.frame_rate,
                         args.ego_motion == "icp" ? std::optional<Eigen::Isometry3d>(pose) : std::nullopt);
      const auto t2 = std::chrono::steady_clock::now();
      detect_ms += std::chrono::duration<double, std::milli>(t1 - t0).count();
      track_ms += std::chrono::duration<double, std::milli>(t2 - t1).count();
      for (const TrackedDetection& t : tracked) {
        if (t.track_id < 0 || (!t.confirmed && !args.all_tracks)) continue;
        const std::vector<KittiObject> in_image = detections_to_kitti({t.detection}, calib, image);
        if (in_image.empty()) continue;
        lines.push_back({scans[i].frame, t.track_id, in_image[0]});
        ids.insert(t.track_id);
      }
      if (args.ego_motion == "icp") previous = cloud;
      ++scans_done;
      std::fprintf(stderr, "\rtrack: sequence %s (%zu/%zu), scan %zu/%zu, %zu tracks alive   ", name.c_str(), s + 1,
                   sequences.size(), i + 1, scans.size(), tracker.tracks().size());
      write_progress(args.progress_file, {{"step_name", "track"},
                                          {"sequence", name},
                                          {"scans_done", scans_done},
                                          {"fraction", (static_cast<double>(s) + (i + 1.0) / scans.size()) /
                                                           static_cast<double>(sequences.size())}});
    }
    write_tracking_results((fs::path(args.out_dir) / (name + ".txt")).string(), lines);
    tracks_written += static_cast<long>(ids.size());
  }
  std::fprintf(stderr, "\n");
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::printf(
      "tracked %zu sequences, %ld scans in %.1f s: detection %.1f ms a scan, tracker %.3f ms a scan; %ld "
      "tracks written to %s\n",
      sequences.size(), scans_done, seconds, detect_ms / std::max<long>(1, scans_done),
      track_ms / std::max<long>(1, scans_done), tracks_written, args.out_dir.c_str());
  return 0;
}

}  // namespace voxeld::cli
