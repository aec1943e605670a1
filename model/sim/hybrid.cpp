#include "sim/hybrid.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "common/error.h"
#include "common/text.h"
#include "geometry/iou.h"
#include "kitti/camera_geometry.h"
#include "sim/ground.h"
#include "sim/raycast.h"
#include "sim/synth_kitti.h"

namespace fs = std::filesystem;

namespace voxeld::sim {

namespace {

// Shares of the simulated types, roughly KITTI's among labelled objects in view.
const char* draw_type(Rng& rng) {
  const double u = rng.uniform();
  if (u < 0.62) return "Car";
  if (u < 0.70) return "Van";
  if (u < 0.73) return "Truck";
  if (u < 0.90) return "Pedestrian";
  return "Cyclist";
}

// Vehicles mostly along the sensor's road (ahead or oncoming), some across it, some at any angle.
double draw_heading(Rng& rng, const std::string& type) {
  if (type == "Pedestrian") return rng.uniform(-M_PI, M_PI);
  const double u = rng.uniform();
  const double base = rng.chance(0.5) ? 0.0 : M_PI;
  if (type == "Cyclist" || u < 0.6) return base + rng.normal(0, 0.08);
  if (u < 0.75) return base + M_PI / 2 + rng.normal(0, 0.08);
  return rng.uniform(-M_PI, M_PI);
}

double margin_of(const std::string& type) {
  return type == "Pedestrian" || type == "Cyclist" ? 0.15 : 0.3;
}

// merge_along_rays with the real scan's ray cells and the inserted scene's index already built.
MergedScan merge_with(const PointCloud& real, const RayCellRanges& real_nearest, const Scene& inserted,
                      const SceneIndex& index, const Scan& simulated, Rng& rng) {
  MergedScan out;
  std::vector<char> keep_real(static_cast<size_t>(real.rows()), 1);
  std::vector<Hit> hits;
  for (Eigen::Index i = 0; i < real.rows() && !inserted.objects.empty(); ++i) {
    const Eigen::Vector3d p(real(i, 0), real(i, 1), real(i, 2));
    const double r = p.norm();
    if (r < 1.0) continue;
    index.cast_all(p / r, r - 0.1, hits);
    for (const Hit& h : hits) {
      if (h.primitive == nullptr || h.primitive->object < 0) continue;
      if (h.primitive->material.pass_through > 0 && rng.chance(h.primitive->material.pass_through)) continue;
      keep_real[static_cast<size_t>(i)] = 0;
      ++out.real_removed;
      break;
    }
  }
  std::vector<char> keep_sim(static_cast<size_t>(simulated.points.rows()), 1);
  for (Eigen::Index i = 0; i < simulated.points.rows(); ++i) {
    const double x = simulated.points(i, 0), y = simulated.points(i, 1), z = simulated.points(i, 2);
    if (real_nearest.nearest(x, y, z) < std::sqrt(x * x + y * y + z * z) - 0.2) {
      keep_sim[static_cast<size_t>(i)] = 0;
      ++out.simulated_dropped;
    }
  }
  const auto kept_real = std::count(keep_real.begin(), keep_real.end(), 1);
  const auto kept_sim = std::count(keep_sim.begin(), keep_sim.end(), 1);
  out.points.resize(kept_real + kept_sim, 4);
  out.object.reserve(static_cast<size_t>(out.points.rows()));
  Eigen::Index at = 0;
  for (Eigen::Index i = 0; i < real.rows(); ++i)
    if (keep_real[static_cast<size_t>(i)]) out.points.row(at++) = real.row(i), out.object.push_back(-1);
  for (Eigen::Index i = 0; i < simulated.points.rows(); ++i) {
    if (!keep_sim[static_cast<size_t>(i)]) continue;
    out.points.row(at++) = simulated.points.row(i);
    out.object.push_back(simulated.object[static_cast<size_t>(i)]);
  }
  return out;
}

}  // namespace

MergedScan merge_along_rays(const PointCloud& real, const Scene& inserted, const Scan& simulated, Rng& rng) {
  RayCellRanges real_nearest;
  for (Eigen::Index i = 0; i < real.rows(); ++i) real_nearest.add(real(i, 0), real(i, 1), real(i, 2));
  return merge_with(real, real_nearest, inserted, SceneIndex(inserted, Eigen::Vector3d::Zero()), simulated, rng);
}

HybridFrame make_hybrid_frame(const KittiFrame& background, const HybridOptions& o, const ObjectBank* bank,
                              uint64_t seed, const LidarModel& lidar) {
  if (!background.calib) throw not_found("hybrid frame: background " + background.id + " has no calibration");
  const Calibration& calib = *background.calib;
  const ImageSize size = background.image_size.value_or(kKittiImageSize);
  Rng rng = Rng::stream(seed, 0);
  const PointCloud& real = background.points;
  const GroundEstimate ground = GroundEstimate::fit(real);

  // What is already there: the labelled objects (DontCare regions have no 3D box).
  std::vector<Box3D> occupied;
  std::vector<int> real_label_box(background.labels.size(), -1);
  for (size_t i = 0; i < background.labels.size(); ++i) {
    const KittiObject& l = background.labels[i];
    if (l.is_dontcare() || !(l.box.h > 0 && l.box.w > 0 && l.box.l > 0)) continue;
    real_label_box[i] = static_cast<int>(occupied.size());
    occupied.push_back(camera_to_lidar_box(l.box, calib));
  }

  // Simulated objects on the real ground, clear of labelled objects and of real above-ground points.
  Scene scene;
  scene.has_ground = false;
  scene.ground.z0 = ground.height(0, 0);
  const int wanted = rng.integer(o.min_objects, o.max_objects);
  for (int attempt = 0; attempt < wanted * 8 && static_cast<int>(scene.objects.size()) < wanted; ++attempt) {
    const std::string type = draw_type(rng);
    const ObjectShape shape = draw_object_shape(rng, type);
    const double range = o.min_range + (o.max_range - o.min_range) * std::pow(rng.uniform(), 1.3);
    const double azimuth = rng.uniform(-0.7, 0.7);
    const double x = range * std::cos(azimuth), y = range * std::sin(azimuth);
    if (!ground.observed(x, y)) continue;
    const double heading = wrap_angle(draw_heading(rng, type));
    const double base = ground.height(x, y);
    const Box3D box{x, y, base + shape.height / 2, shape.length, shape.width, shape.height, heading};
    Rect2D footprint = bev_rect(box);
    footprint.length += 2 * margin_of(type), footprint.width += 2 * margin_of(type);
    const bool collides = std::any_of(occupied.begin(), occupied.end(), [&](const Box3D& b) {
      return rotated_intersection_area(footprint, bev_rect(b)) > 0;
    });
    if (collides || above_ground_points_in(real, ground, box, margin_of(type)) > 2) continue;
    add_object(scene, rng, shape, x, y, base, heading);
    occupied.push_back(box);
  }

  HybridFrame frame;
  // The inserted objects as the sensor sees them alone, then merged with the real returns along the rays.
  const Scan scan = scan_scene(scene, lidar, rng);
  RayCellRanges real_nearest;
  for (Eigen::Index i = 0; i < real.rows(); ++i) real_nearest.add(real(i, 0), real(i, 1), real(i, 2));
  const SceneIndex index(scene, Eigen::Vector3d::Zero());
  MergedScan merged = merge_with(real, real_nearest, scene, index, scan, rng);
  frame.points = std::move(merged.points);
  frame.real_removed = merged.real_removed;

  // Real objects from the bank, turned about the sensor, merged along the rays as well.
  std::vector<PlacedObject> pasted;
  if (bank != nullptr && o.bank_objects > 0) {
    PasteOptions paste;
    paste.count = o.bank_objects;
    paste.types = o.bank_types;
    pasted = paste_from_bank(frame.points, occupied, *bank, ground, paste, rng);
  }

  // Labels: the real ones, with occlusion raised where inserted objects hide their points now.
  for (size_t i = 0; i < background.labels.size(); ++i) {
    KittiObject label = background.labels[i];
    if (real_label_box[i] >= 0 && label.occluded >= 0 && label.occluded < 3) {
      const Box3D& box = occupied[static_cast<size_t>(real_label_box[i])];
      const int before = count_points_in_box(box, real), after = count_points_in_box(box, frame.points);
      if (before > 0) label.occluded = std::max(label.occluded, occlusion_level(1.0 - double(after) / before));
    }
    frame.labels.push_back(label);
  }
  for (size_t k = 0; k < scene.objects.size(); ++k) {
    const SceneObject& obj = scene.objects[k];
    auto label = simulated_label(obj.type, obj.box, 0, calib, size);
    if (!label) continue;
    if (!label->is_dontcare()) {
      const double hidden = hidden_fraction(scene, index, static_cast<int>(k), [&](const Eigen::Vector3d& t) {
        return real_nearest.nearest(t.x(), t.y(), t.z()) < t.norm() - 0.2;
      });
      label->occluded = occlusion_level(hidden);
    }
    frame.labels.push_back(*label);
    ++frame.inserted;
  }
  for (const PlacedObject& p : pasted) {
    auto label = simulated_label(p.type, p.box, occlusion_level(p.hidden), calib, size);
    if (!label) continue;
    frame.labels.push_back(*label);
    ++frame.pasted;
  }
  return frame;
}

void write_hybrid_dataset(const HybridDatasetOptions& o, const std::function<void(int, int)>& progress) {
  if (o.out_dir.empty()) throw invalid_input("simulate: --out is required");
  if (o.frames <= 0) throw invalid_input("simulate: --frames must be positive, got " + std::to_string(o.frames));
  if (o.frame.bank_objects < 0 || o.frame.bank_objects > 50)
    throw invalid_input("simulate: --bank-objects must be in [0, 50], got " + std::to_string(o.frame.bank_objects));
  if (o.frame.bank_objects > 0 && o.bank_root.empty())
    throw invalid_input("simulate: --bank-objects needs --bank ROOT[:SPLIT]");
  const KittiIndex index = KittiIndex::open(o.backgrounds_root);
  const std::vector<std::string> ids = index.split_frames(o.backgrounds_split);
  if (ids.empty()) throw invalid_input(o.backgrounds_root + ": no background frames");
  ObjectBank bank;
  if (!o.bank_root.empty()) {
    bank = build_object_bank(o.bank_root, o.bank_split, o.frame.bank_types, 20);
    std::fprintf(stderr, "object bank: %zu objects (%d cars) from %s\n", bank.objects.size(), bank.count("Car"),
                 o.bank_root.c_str());
  }
  std::vector<KittiFrame> backgrounds(ids.size());
  for (size_t i = 0; i < ids.size(); ++i) {
    backgrounds[i] = index.load(ids[i]);
    if (!backgrounds[i].calib) throw not_found(o.backgrounds_root + ": frame " + ids[i] + " has no calibration");
  }

  const fs::path root(o.out_dir), training = root / "training";
  make_tree_dirs(o.out_dir, {"velodyne", "label_2", "calib"});
  for_each_frame_parallel(
      o.frames,
      [&](int i, const std::string& id) {
        const KittiFrame& bg = backgrounds[static_cast<size_t>(i) % backgrounds.size()];
        const HybridFrame f = make_hybrid_frame(bg, o.frame, bank.objects.empty() ? nullptr : &bank,
                                                splitmix64(o.seed) ^ splitmix64(static_cast<uint64_t>(i) + 1));
        write_kitti_bin((training / "velodyne" / (id + ".bin")).string(), f.points);
        write_labels((training / "label_2" / (id + ".txt")).string(), f.labels);
        text::write_file_atomic((training / "calib" / (id + ".txt")).string(), format_calibration(*bg.calib));
      },
      progress);
  std::string list, sources;
  for (int i = 0; i < o.frames; ++i) {
    char id[16];
    std::snprintf(id, sizeof(id), "%06d", i);
    list += std::string(id) + "\n";
    sources += std::string(id) + " " + o.backgrounds_root + ":" + ids[static_cast<size_t>(i) % ids.size()] + "\n";
  }
  text::write_file_atomic((root / "ImageSets" / "train.txt").string(), list);
  text::write_file_atomic((root / "ImageSets" / "trainval.txt").string(), list);
  text::write_file_atomic((root / "backgrounds.txt").string(), sources);
}

}  // namespace voxeld::sim
