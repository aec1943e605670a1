#include <chrono>
#include <cstdio>
#include <filesystem>

#include "cli/commands.h"
#include "cli/job_progress.h"
#include "common/error.h"
#include "detector/results.h"
#include "detector/sample.h"
#include "format/detections_json.h"
#include "kitti/dataset.h"
#include "net/detector.h"
#include "net/surround.h"
#include "render/render.h"

namespace fs = std::filesystem;

namespace voxeld::cli {

namespace {

void print_times(const StageTimes& t) {
  std::fprintf(stderr,
               "stages (ms): voxelize %.1f, vfe %.1f, backbone_3d %.1f, backbone_2d %.1f, dense_head %.1f, "
               "roi_head %.1f, postprocess %.1f, total %.1f\n",
               t.voxelize, t.vfe, t.backbone_3d, t.backbone_2d, t.dense_head, t.roi_head, t.postprocess, t.total());
}

std::vector<DrawBox> draw_boxes(const std::vector<Detection>& dets) {
  std::vector<DrawBox> boxes;
  for (const Detection& d : dets) boxes.push_back({d.box, d.label, d.score, BoxStyle::Prediction});
  return boxes;
}

}  // namespace

int run_detect(const DetectArgs& args) {
  if (args.model.empty()) throw invalid_input("detect needs --model CHECKPOINT");
  if (args.cloud_file.empty() == args.data_root.empty()) {
    throw invalid_input("give either one point cloud FILE or --data ROOT --frames LIST --out DIR");
  }
  const FieldOfView fov = parse_field_of_view(args.fov, "--fov");
  if (fov == FieldOfView::Full && args.cloud_file.empty())
    throw invalid_input(
        "--fov full: KITTI result files (--data) hold the camera's view only; detect one FILE, or "
        "use --fov front");
  set_compute_threads(args.threads);
  auto detector = Detector::load(args.model);
  detector->set_device(args.device);
  const DetectorConfig& config = detector->config();
  DetectOptions options;
  options.score_threshold = args.score_threshold;
  options.nms_iou = args.nms_iou;
  options.first_stage_only = args.first_stage_only;
  options.test_time_flip = args.test_time_flip;
  if (args.first_stage_only && !config.roi_head)
    std::fprintf(stderr, "note: %s has one stage; --first-stage-only changes nothing\n", args.model.c_str());
  if (!args.cloud_file.empty()) {
    const PointCloud cloud = read_point_cloud(args.cloud_file);
    std::optional<Calibration> calib;
    if (!args.calib_file.empty()) calib = read_calibration(args.calib_file);
    StageTimes times;
    std::vector<Detection> dets;
    BevOptions bev;
    if (fov == FieldOfView::Full) {
      SurroundDetector surround(*detector);
      dets = surround.detect(cloud, &times, options);
      bev = bev_all_around(surround.geometry().full_radius);
    } else {
      dets = detector->detect(crop_points(cloud, calib, std::nullopt, config), &times, options);
    }
    if (args.json) {
      std::printf("%s\n", format::detections_json(dets, static_cast<long>(cloud.rows()), times,
                                                  calib ? &*calib : nullptr, std::nullopt, fov)
                              .dump(2)
                              .c_str());
    } else {
      for (const Detection& d : dets) {
        std::printf("%s %.3f  [%.2f, %.2f, %.2f, %.2f, %.2f, %.2f, %.3f]\n", d.label.c_str(), d.score, d.box.x, d.box.y,
                    d.box.z, d.box.dx, d.box.dy, d.box.dz, d.box.heading);
      }
    }
    std::fflush(stdout);  // the answer whole before the stage times on stderr, where both go to one terminal
    print_times(times);
    if (!args.render_dir.empty()) {
      fs::create_directories(args.render_dir);
      const std::string out =
          (fs::path(args.render_dir) / (fs::path(args.cloud_file).stem().string() + "_bev.png")).string();
      write_png(out, render_bev_png(cloud, draw_boxes(dets), bev));
      std::fprintf(stderr, "picture: %s\n", out.c_str());
    }
    return 0;
  }

  if (args.out_dir.empty()) throw invalid_input("--data needs --out RESULT_DIR");
  const KittiIndex index = KittiIndex::open(args.data_root);
  std::vector<std::string> ids =
      args.frames.empty() || args.frames == "all" ? index.frame_ids(args.split) : read_image_set(args.frames);
  if (ids.empty())
    throw invalid_input((args.frames.empty() || args.frames == "all" ? args.data_root : args.frames) +
                        ": lists no frames");
  std::error_code ec;
  fs::create_directories(args.out_dir, ec);
  if (ec) throw io_error(args.out_dir + ": cannot create directory");
  StageTimes sum;
  install_stop_handler();
  const auto start = std::chrono::steady_clock::now();
  for (size_t i = 0; i < ids.size(); ++i) {
    if (stop_requested()) {
      std::fprintf(stderr, "\ndetect: stopped on request after %zu of %zu frames\n", i, ids.size());
      return kExitCancelled;
    }
    const KittiFrame frame = index.load(ids[i], args.split);
    if (!frame.calib) throw not_found(args.data_root + ": frame " + ids[i] + " has no calibration");
    const PointCloud points = crop_points(frame.points, frame.calib, frame.image_size, config);
    StageTimes t;
    const auto dets = detector->detect(points, &t, options);
    sum += t;
    write_results((fs::path(args.out_dir) / (ids[i] + ".txt")).string(),
                  detections_to_kitti(dets, *frame.calib, frame.image_size.value_or(kKittiImageSize)));
    if (!args.render_dir.empty()) {
      fs::create_directories(args.render_dir);
      write_png((fs::path(args.render_dir) / (ids[i] + "_bev.png")).string(),
                render_bev_png(frame.points, draw_boxes(dets), BevOptions{}));
    }
    std::fprintf(stderr, "\rdetect: %zu/%zu frames, %.0f ms a frame   ", i + 1, ids.size(), sum.total() / (i + 1));
    const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    write_progress(args.progress_file, {{"step_name", "detect"},
                                        {"frames_done", i + 1},
                                        {"frames", ids.size()},
                                        {"fraction", static_cast<double>(i + 1) / ids.size()},
                                        {"eta_seconds", elapsed / (i + 1) * (ids.size() - i - 1)}});
  }
  std::fprintf(stderr, "\n");
  const double n = std::max<size_t>(1, ids.size());
  print_times({sum.voxelize / n, sum.vfe / n, sum.backbone_3d / n, sum.backbone_2d / n, sum.dense_head / n,
               sum.roi_head / n, sum.postprocess / n});
  std::printf("wrote %zu result files to %s\n", ids.size(), args.out_dir.c_str());
  return 0;
}

}  // namespace voxeld::cli
