#include <cstdio>
#include <filesystem>

#include "cli/commands.h"
#include "common/error.h"
#include "kitti/camera_geometry.h"
#include "kitti/dataset.h"
#include "render/render.h"

namespace fs = std::filesystem;

namespace voxeld::cli {

namespace {

struct RenderInput {
  std::string name;  // output file stem
  PointCloud points;
  std::optional<Calibration> calib;
  std::vector<KittiObject> labels;
  std::string image_path;
};

std::vector<DrawBox> label_boxes(const std::vector<KittiObject>& labels, const Calibration& calib) {
  std::vector<DrawBox> boxes;
  for (const KittiObject& o : labels) {
    if (o.is_dontcare()) continue;  // DontCare regions are 2D only; their 3D fields are -1000 placeholders
    boxes.push_back(
        {camera_to_lidar_box(o.box, calib), o.type, o.score, o.score ? BoxStyle::Prediction : BoxStyle::GroundTruth});
  }
  return boxes;
}

void render_one(const RenderInput& in, const RenderArgs& args) {
  BevOptions bev;
  bev.metres_per_pixel = args.metres_per_pixel;
  bev.color = args.color == "reflectance" ? PointColor::Reflectance : PointColor::Height;
  const std::vector<DrawBox> boxes = in.calib ? label_boxes(in.labels, *in.calib) : std::vector<DrawBox>{};

  const std::string bev_path = (fs::path(args.out_dir) / (in.name + "_bev.png")).string();
  write_png(bev_path, render_bev_png(in.points, boxes, bev));
  std::printf("%s: %ld points, %zu boxes -> %s", in.name.c_str(), static_cast<long>(in.points.rows()), boxes.size(),
              bev_path.c_str());
  if (in.calib && !in.image_path.empty()) {
    const std::string camera_path = (fs::path(args.out_dir) / (in.name + "_camera.png")).string();
    write_png(camera_path, render_camera_png(in.image_path, &in.points, boxes, *in.calib));
    std::printf(", %s", camera_path.c_str());
  }
  std::printf("\n");
  std::fflush(stdout);
}

}  // namespace

int run_render(const RenderArgs& args) {
  if (args.color != "height" && args.color != "reflectance") {
    throw invalid_input("--color must be height or reflectance, got '" + args.color + "'");
  }
  if (args.data_root.empty() == args.cloud_file.empty()) {
    throw invalid_input("give either --data ROOT with --frame ID, or one point cloud FILE");
  }
  std::error_code ec;
  fs::create_directories(args.out_dir, ec);
  if (ec || !fs::is_directory(args.out_dir)) throw io_error(args.out_dir + ": cannot create output directory");

  if (!args.cloud_file.empty()) {
    if (!args.labels_file.empty() && args.calib_file.empty()) {
      throw invalid_input("--labels needs --calib: KITTI labels are in the camera frame");
    }
    if (!args.image_file.empty() && args.calib_file.empty()) {
      throw invalid_input("--image needs --calib to project the boxes into it");
    }
    RenderInput in;
    in.name = fs::path(args.cloud_file).stem().string();
    in.points = read_point_cloud(args.cloud_file);
    if (!args.calib_file.empty()) in.calib = read_calibration(args.calib_file);
    if (!args.labels_file.empty()) in.labels = read_labels(args.labels_file);
    in.image_path = args.image_file;
    render_one(in, args);
    return 0;
  }

  if (args.frames.empty()) throw invalid_input("--data needs --frame ID (repeatable, or 'all')");
  const KittiIndex index = KittiIndex::open(args.data_root);
  std::vector<std::string> ids = args.frames;
  if (ids.size() == 1 && ids[0] == "all") ids = index.frame_ids(args.split);
  size_t done = 0;
  for (const std::string& id : ids) {
    const KittiFramePaths paths = index.paths(id, args.split);
    KittiFrame frame = index.load(id, args.split);
    RenderInput in{id, std::move(frame.points), frame.calib, std::move(frame.labels), paths.image};
    std::printf("[%zu/%zu] ", ++done, ids.size());
    render_one(in, args);
  }
  return 0;
}

}  // namespace voxeld::cli
