// Training samples: a frame's points (cropped to the camera's view as KITTI trains) and its ground truth in the
// LiDAR frame, the ground-truth database for copy-paste augmentation, and the augmentations themselves.
#pragma once

#include <vector>

#include "detector/config.h"
#include "detector/targets.h"
#include "kitti/dataset.h"
#include "sim/ground.h"
#include "sim/object_bank.h"
#include "sim/rng.h"

namespace voxeld {

struct Sample {
  std::string id;
  PointCloud points;  // (N, 4)
  std::vector<GroundTruth> gt;
  std::optional<sim::GroundEstimate> ground;  // estimated where real objects are pasted (aug_bank_objects)
};

// KITTI labels -> ground truth: classes of the config by index, their neighbours (Van for Car, Person_sitting for
// Pedestrian) as ignored boxes, everything else dropped. Points are cropped to the left camera's view when the
// config says so; a frame without its image uses KITTI's 1242 x 375.
Sample make_sample(const KittiFrame& frame, const DetectorConfig& config);
std::vector<GroundTruth> ground_truth_of(const std::vector<KittiObject>& labels, const Calibration& calib,
                                         const DetectorConfig& config);
PointCloud crop_points(const PointCloud& points, const std::optional<Calibration>& calib,
                       const std::optional<ImageSize>& image, const DetectorConfig& config);

struct GtDatabase {
  struct Entry {
    Box3D box;
    int class_index;
    PointCloud points;  // (M, 4), LiDAR frame, where the object was
  };
  std::vector<Entry> entries;
  std::vector<std::vector<size_t>> by_class;  // entries' indices of each class index present (classes alike)
};

// Every labelled object of the samples with at least min_points points inside its box.
GtDatabase build_gt_database(const std::vector<Sample>& samples, int min_points);

// The seed's augmentations in order: ground-truth sampling (paste up to aug_gt_sampling boxes that collide with
// nothing; each paste draws a class uniformly, then one of its objects, so a frame's rare pedestrians and cyclists
// are pasted as often as its cars), real objects from the bank (up to aug_bank_objects, where the sample has a ground
// estimate: turned about the sensor, on the ground, merged along the rays), per-object rotation and translation
// (skipped for an object whose new box would collide), hard negatives from the negative bank (up to
// aug_negative_objects, placed as the bank's objects but unlabelled), then global flip, rotation and scaling.
void augment(Sample& sample, const DetectorConfig& config, const GtDatabase* database, sim::Rng& rng,
             const sim::ObjectBank* bank = nullptr, const sim::ObjectBank* negatives = nullptr);

}  // namespace voxeld
