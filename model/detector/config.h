// The detector's configuration: every setting of voxelization, the network stages, anchors, losses, training
// and post-processing, read from a `key = value` text (the same text a checkpoint carries) and validated loudly:
// an unknown key or a value out of range is an error naming the key and what is allowed. Grid sizes are derived
// here, once.
#pragma once

#include <array>
#include <string>
#include <vector>

namespace voxeld {

struct AnchorClass {
  std::string name;  // KITTI class
  double length = 3.9, width = 1.6, height = 1.56;
  double z_centre = -1.0;                  // anchor centre height, LiDAR frame
  double matched = 0.6, unmatched = 0.45;  // BEV IoU: positive at >= matched, negative below unmatched
};

enum class VfeKind { Stacked, Single, HandcraftedBev };
// backbone_3d: VoxelNet's dense Conv3D layers, none, or sparse convolution (submanifold and strided, Voxel R-CNN
// style).
enum class MiddleKind { Conv3d, None, Sparse };
enum class LossKind { Paper, Focal };
enum class OptimizerKind { Sgd, AdamOneCycle };

struct DetectorConfig {
  std::string name = "custom";
  // Voxelization.
  std::array<double, 6> point_range = {0, -40, -3, 70.4, 40, 1};  // x_min y_min z_min x_max y_max z_max
  std::array<double, 3> voxel_size = {0.2, 0.2, 0.4};             // x y z
  int max_points_per_voxel = 35;                                  // T
  int max_voxels_train = 20000, max_voxels_test = 40000;
  bool crop_to_camera = true;  // train and detect on the points in the left camera's view, as KITTI does
  // vfe
  VfeKind vfe = VfeKind::Stacked;
  std::vector<int> vfe_channels = {32, 128};  // outputs of the VFE layers (stacked); single uses the first
  int vfe_out = 128;                          // the final linear layer, max-pooled into one feature a voxel
  // backbone_3d (the middle layers) and map_to_bev
  MiddleKind middle = MiddleKind::Conv3d;
  std::vector<int> middle_channels = {64, 64, 64};
  // backbone_2d (VoxelNet's RPN blocks)
  std::vector<int> rpn_layers = {4, 6, 6};
  std::vector<int> rpn_strides = {2, 2, 2};
  std::vector<int> rpn_filters = {128, 128, 256};
  std::vector<int> rpn_upsample_strides = {1, 2, 4};
  std::vector<int> rpn_upsample_filters = {256, 256, 256};
  // dense_head
  std::vector<AnchorClass> classes = {AnchorClass{"Car"}};
  std::vector<double> anchor_rotations = {0.0, 1.5707963267948966};
  LossKind loss = LossKind::Paper;
  bool direction_classifier = false;
  double weight_positive = 1.5, weight_negative = 1.0, weight_regression = 1.0, weight_direction = 0.2;
  double focal_alpha = 0.25, focal_gamma = 2.0;
  // Training.
  OptimizerKind optimizer = OptimizerKind::Sgd;
  double lr = 0.01;
  int lr_decay_epoch = 15;  // SGD: lr x 0.1 after this epoch (the seed: 0.01 for the first 15 epochs)
  double momentum = 0.9, weight_decay = 1e-4;
  int epochs = 30, batch_size = 2;
  double grad_clip = 10.0;
  // Augmentation.
  double aug_object_rotation = 0.3141592653589793;  // U[-a, a] per object
  double aug_object_translation = 1.0;              // N(0, s) per object, x and y
  std::array<double, 2> aug_global_scale = {0.95, 1.05};
  double aug_global_rotation = 0.7853981633974483;  // U[-a, a]
  bool aug_flip = true;                             // mirror y with probability 0.5
  int aug_gt_sampling = 0;                          // ground-truth boxes pasted a frame (0 = off)
  int aug_gt_min_points = 5;
  // Post-processing.
  double score_threshold = 0.3;
  double nms_iou = 0.1;
  int nms_pre = 1000, nms_post = 100;

  // Derived: voxel grid (nx, ny, nz) and the BEV feature map the head sees.
  std::array<int, 3> grid() const;
  int feature_stride() const;              // BEV cells of the grid per feature-map cell
  std::array<int, 2> feature_map() const;  // (ny', nx')

  void validate() const;
};

// "kitti_voxelnet" (the paper's settings), "cpu_default" (trains on SynthKITTI on 2 cores) or a file path.
DetectorConfig load_config(const std::string& name_or_path);
DetectorConfig parse_config(const std::string& text, const std::string& source);
std::string format_config(const DetectorConfig& config);
// The config with "key=value" overrides applied through its own text, so every value is parsed and validated as
// in a file; an unknown key or a bad value throws naming the source.
DetectorConfig with_overrides(const DetectorConfig& config, const std::vector<std::string>& key_values,
                              const std::string& source);
std::vector<std::string> builtin_config_names();

}  // namespace voxeld
