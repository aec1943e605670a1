// SynthKITTI: whole KITTI training trees from the simulator. Every frame is a new street scene scanned by the
// HDL-64E model, labelled as KITTI labels its frames (only objects in the left camera's view, 2D boxes from the
// projection clipped to the image, truncation, occlusion from the fraction hidden, DontCare for far or tiny
// objects), under a real KITTI calibration (the 2011_09_26 recording day). Frames are independent and seeded
// by (seed, frame index), so output is byte-identical whatever the thread count.
#pragma once

#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "kitti/calib.h"
#include "kitti/camera_geometry.h"
#include "kitti/label.h"
#include "sim/lidar.h"
#include "sim/raycast.h"

namespace voxeld::sim {

// The calibration of KITTI's 2011_09_26 recording day and its left colour camera's image size.
const Calibration& kitti_calibration();
ImageSize kitti_image_size();

struct SynthFrame {
  PointCloud points;                     // (N, 4)
  std::vector<int> point_object;         // (N,) scene object of each point, -1 background
  std::vector<KittiObject> labels;       // as label_2 holds them
  std::vector<int> label_object;         // scene object of each label (DontCare included)
  std::vector<int> points_in_label;      // LiDAR points on each labelled object
  std::vector<unsigned char> image_png;  // image_2, when asked for
};

// The KITTI label SynthKITTI gives an object box: nullopt outside the camera's view; DontCare beyond 70 m or under
// 18 px high; else the type, truncation (the share of points spread through the box that fall outside the image),
// the given occlusion level, the 2D box of the projection clipped to the image, and alpha.
std::optional<KittiObject> simulated_label(const std::string& type, const Box3D& box, int occluded,
                                           const Calibration& calib, ImageSize size);
// Fraction of an object hidden from the sensor: rays to points on the object's own primitives that meet something
// else first, or for which `blocked(target)` says something outside the scene (a real return) is nearer.
double hidden_fraction(const Scene& scene, const SceneIndex& index, int object,
                       const std::function<bool(const Eigen::Vector3d&)>& blocked = {});
// KITTI's occlusion levels from the hidden fraction: 0 under 0.2, 1 under 0.55, 2 under 0.95, else 3.
int occlusion_level(double hidden);

SynthFrame generate_frame(uint64_t seed, int index, bool with_image, const LidarModel& lidar = {},
                          const SceneOptions& scene = {});

struct SynthOptions {
  std::string out_dir;
  int frames = 100;
  uint64_t seed = 0;
  bool images = true;
  double val_fraction = 0.2;  // every 1/val_fraction-th frame goes to ImageSets/val.txt
  SceneOptions scene;         // what every frame's street is drawn from
  void validate() const;
};

// Creates ROOT/training/SUB for each of `subs` and ROOT/ImageSets; throws naming the directory it cannot create.
void make_tree_dirs(const std::string& root, const std::vector<std::string>& subs);
// Runs write_frame(i, "NNNNNN") for frames 0 .. count-1 in parallel (OpenMP), calling progress(done, count) from one
// thread at a time; the first exception a frame throws is rethrown once the loop is over.
void for_each_frame_parallel(int count, const std::function<void(int, const std::string&)>& write_frame,
                             const std::function<void(int, int)>& progress);

// Writes OUT/training/{velodyne,label_2,calib,image_2}/NNNNNN.* and OUT/ImageSets/{train,val,trainval}.txt.
// `progress(done, total)` is called as frames finish (from one thread at a time).
void write_dataset(const SynthOptions& options, const std::function<void(int, int)>& progress = {});

// Draws the camera image of a scene (painter's algorithm over the primitives, ground by ray per pixel row).
std::vector<unsigned char> render_scene_image(const Scene& scene, const Calibration& calib, ImageSize size);

}  // namespace voxeld::sim
