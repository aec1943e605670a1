#include "sim/synth_kitti.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <mutex>

#include "common/error.h"
#include "common/text.h"
#include "sim/raycast.h"

namespace fs = std::filesystem;

namespace voxeld::sim {

const Calibration& kitti_calibration() {
  static const Calibration calib = [] {
    // calib_cam_to_cam.txt and calib_velo_to_cam.txt of 2011_09_26, as the KITTI object files carry them.
    const char* text =
        "P0: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 "
        "0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
        "P1: 7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 1.728540e+02 "
        "0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
        "P2: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 "
        "2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n"
        "P3: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 "
        "2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03\n"
        "R0_rect: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 "
        "4.351614e-03 9.999631e-01\n"
        "Tr_velo_to_cam: 7.533745e-03 -9.999714e-01 -6.166020e-04 -4.069766e-03 1.480249e-02 7.280733e-04 "
        "-9.998902e-01 -7.631618e-02 9.998621e-01 7.523790e-03 1.480755e-02 -2.717806e-01\n"
        "Tr_imu_to_velo: 9.999976e-01 7.553071e-04 -2.035826e-03 -8.086759e-01 -7.854027e-04 9.998898e-01 "
        "-1.482298e-02 3.195559e-01 2.024406e-03 1.482454e-02 9.998881e-01 -7.997231e-01\n";
    return parse_calibration(text, "SynthKITTI calibration");
  }();
  return calib;
}

ImageSize kitti_image_size() {
  return kKittiImageSize;
}

namespace {

constexpr double kMaxLabelRange = 70.0;   // beyond: DontCare, as KITTI leaves far objects to DontCare regions
constexpr double kMinLabelHeightPx = 18;  // smaller 2D boxes: DontCare

bool in_image(const Calibration& calib, ImageSize size, const Eigen::Vector3d& lidar_point) {
  const Eigen::Vector3d rect = calib.lidar_to_camera(lidar_point);
  if (rect.z() < 0.1) return false;
  const Eigen::Vector2d uv = calib.camera_to_image(rect);
  return uv.x() >= 0 && uv.x() < size.width && uv.y() >= 0 && uv.y() < size.height;
}

// Points spread through a box (4 x 4 x 4), LiDAR frame.
std::vector<Eigen::Vector3d> box_samples(const Box3D& b) {
  std::vector<Eigen::Vector3d> out;
  const double c = std::cos(b.heading), s = std::sin(b.heading);
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j)
      for (int k = 0; k < 4; ++k) {
        const double lx = ((i + 0.5) / 4 - 0.5) * b.dx, ly = ((j + 0.5) / 4 - 0.5) * b.dy;
        const double lz = ((k + 0.5) / 4 - 0.5) * b.dz;
        out.emplace_back(b.x + c * lx - s * ly, b.y + s * lx + c * ly, b.z + lz);
      }
  return out;
}

}  // namespace

double hidden_fraction(const Scene& scene, const SceneIndex& index, int object,
                       const std::function<bool(const Eigen::Vector3d&)>& blocked) {
  int total = 0, hidden = 0;
  std::vector<Hit> hits;
  for (const Primitive& p : scene.primitives) {
    if (p.object != object) continue;
    // Aim at the primitive's centre and four points around it.
    const Eigen::Vector3d offsets[5] = {{0, 0, 0},
                                        {0, 0, 0.6 * p.half.z()},
                                        {0, 0, -0.6 * p.half.z()},
                                        {0.6 * p.half.x(), 0, 0},
                                        {-0.6 * p.half.x(), 0, 0}};
    for (const Eigen::Vector3d& o : offsets) {
      const Eigen::Vector3d target =
          p.centre + Eigen::Vector3d(std::cos(p.yaw) * o.x(), std::sin(p.yaw) * o.x(), o.z());
      const double distance = target.norm();
      if (distance < 0.5) continue;
      ++total;
      if (blocked && blocked(target)) {
        ++hidden;
        continue;
      }
      index.cast_all(target / distance, distance, hits);
      for (const Hit& h : hits) {
        if (h.primitive != nullptr && h.primitive->object == object) break;                 // reached the object itself
        if (h.primitive != nullptr && h.primitive->material.pass_through >= 0.5) continue;  // glass
        ++hidden;
        break;
      }
    }
  }
  return total == 0 ? 1.0 : static_cast<double>(hidden) / total;
}

int occlusion_level(double hidden) {
  if (hidden < 0.2) return 0;
  if (hidden < 0.55) return 1;
  if (hidden < 0.95) return 2;
  return 3;  // fully hidden: KITTI's "unknown"
}

std::optional<KittiObject> simulated_label(const std::string& type, const Box3D& box, int occluded,
                                           const Calibration& calib, ImageSize size) {
  const CameraBox cam = lidar_to_camera_box(box, calib);
  if (cam.z < 0.5) return std::nullopt;  // behind the camera
  const auto box2d = project_to_image_box(camera_box_corners(cam), calib, size);
  if (!box2d) return std::nullopt;  // outside the camera's view: KITTI labels nothing there
  KittiObject label;
  label.bbox = *box2d;
  const double range = std::hypot(box.x, box.y);
  if (range > kMaxLabelRange || box2d->height() < kMinLabelHeightPx) {
    label.type = "DontCare";
    label.truncated = -1;
    label.occluded = -1;
    label.alpha = -10;
    label.box = CameraBox{-1, -1, -1, -1000, -1000, -1000, -10};
    return label;
  }
  label.type = type;
  int outside = 0;
  const auto samples = box_samples(box);
  for (const auto& s : samples) outside += in_image(calib, size, s) ? 0 : 1;
  label.truncated = std::round(100.0 * outside / static_cast<double>(samples.size())) / 100.0;
  label.occluded = occluded;
  label.box = cam;
  label.alpha = observation_alpha(cam);
  return label;
}

SynthFrame generate_frame(uint64_t seed, int index, bool with_image, const LidarModel& lidar,
                          const SceneOptions& scene_options) {
  Rng scene_rng = Rng::stream(seed, static_cast<uint64_t>(index) * 2);
  Rng scan_rng = Rng::stream(seed, static_cast<uint64_t>(index) * 2 + 1);
  const Scene scene = generate_scene(scene_rng, scene_options);
  const Scan scan = scan_scene(scene, lidar, scan_rng);
  const Calibration& calib = kitti_calibration();
  const ImageSize size = kitti_image_size();

  SynthFrame frame;
  frame.points = scan.points;
  frame.point_object = scan.object;
  std::vector<int> points_per_object(scene.objects.size(), 0);
  for (int o : scan.object)
    if (o >= 0) ++points_per_object[static_cast<size_t>(o)];

  const SceneIndex index_from_sensor(scene, Eigen::Vector3d::Zero());
  for (size_t i = 0; i < scene.objects.size(); ++i) {
    const SceneObject& obj = scene.objects[i];
    auto label = simulated_label(obj.type, obj.box, 0, calib, size);
    if (!label) continue;
    if (!label->is_dontcare())
      label->occluded = occlusion_level(hidden_fraction(scene, index_from_sensor, static_cast<int>(i)));
    frame.labels.push_back(*label);
    frame.label_object.push_back(static_cast<int>(i));
    frame.points_in_label.push_back(points_per_object[i]);
  }
  if (with_image) frame.image_png = render_scene_image(scene, calib, size);
  return frame;
}

void SynthOptions::validate() const {
  if (out_dir.empty()) throw invalid_input("simulate: --out is required");
  if (frames <= 0) throw invalid_input("simulate: --frames must be positive, got " + std::to_string(frames));
  if (frames > 1000000) throw invalid_input("simulate: --frames must be at most 1000000");
  if (!(val_fraction >= 0 && val_fraction < 1)) throw invalid_input("simulate: --val-fraction must be in [0, 1)");
  if (!(scene.road_turn >= 0 && scene.road_turn <= M_PI))
    throw invalid_input("simulate: --road-turn must be in [0, 180] degrees");
}

void make_tree_dirs(const std::string& root, const std::vector<std::string>& subs) {
  std::error_code ec;
  for (const std::string& sub : subs) {
    const fs::path dir = fs::path(root) / "training" / sub;
    fs::create_directories(dir, ec);
    if (ec) throw io_error(dir.string() + ": cannot create directory: " + ec.message());
  }
  fs::create_directories(fs::path(root) / "ImageSets", ec);
  if (ec) throw io_error((fs::path(root) / "ImageSets").string() + ": cannot create directory: " + ec.message());
}

void for_each_frame_parallel(int count, const std::function<void(int, const std::string&)>& write_frame,
                             const std::function<void(int, int)>& progress) {
  std::atomic<int> done{0};
  std::mutex progress_mutex;
  std::exception_ptr failure;
#pragma omp parallel for schedule(dynamic, 1)
  for (int i = 0; i < count; ++i) {
    try {
      char id[16];
      std::snprintf(id, sizeof(id), "%06d", i);
      write_frame(i, id);
      const int finished = ++done;
      if (progress) {
        std::lock_guard<std::mutex> lock(progress_mutex);
        progress(finished, count);
      }
    } catch (...) {
      std::lock_guard<std::mutex> lock(progress_mutex);
      if (!failure) failure = std::current_exception();
    }
  }
  if (failure) std::rethrow_exception(failure);
}

void write_dataset(const SynthOptions& options, const std::function<void(int, int)>& progress) {
  options.validate();
  const fs::path root(options.out_dir), training = root / "training";
  std::vector<std::string> subs = {"velodyne", "label_2", "calib"};
  if (options.images) subs.push_back("image_2");
  make_tree_dirs(options.out_dir, subs);
  // Probe writability now rather than after minutes of simulation.
  text::write_file_atomic((root / "ImageSets" / ".write_test").string(), "");
  std::error_code ec;
  fs::remove(root / "ImageSets" / ".write_test", ec);

  const std::string calib_text = format_calibration(kitti_calibration());
  for_each_frame_parallel(
      options.frames,
      [&](int i, const std::string& id) {
        const SynthFrame f = generate_frame(options.seed, i, options.images, {}, options.scene);
        write_kitti_bin((training / "velodyne" / (id + ".bin")).string(), f.points);
        write_labels((training / "label_2" / (id + ".txt")).string(), f.labels);
        text::write_file_atomic((training / "calib" / (id + ".txt")).string(), calib_text);
        if (options.images) {
          text::write_file_atomic(
              (training / "image_2" / (id + ".png")).string(),
              std::string_view(reinterpret_cast<const char*>(f.image_png.data()), f.image_png.size()));
        }
      },
      progress);

  std::string train, val, all;
  const int every =
      options.val_fraction > 0 ? std::max(2, static_cast<int>(std::lround(1.0 / options.val_fraction))) : 0;
  for (int i = 0; i < options.frames; ++i) {
    char line[16];
    std::snprintf(line, sizeof(line), "%06d\n", i);
    all += line;
    ((every > 0 && i % every == every - 1) ? val : train) += line;
  }
  text::write_file_atomic((root / "ImageSets" / "train.txt").string(), train);
  text::write_file_atomic((root / "ImageSets" / "val.txt").string(), val);
  text::write_file_atomic((root / "ImageSets" / "trainval.txt").string(), all);
}

}  // namespace voxeld::sim
