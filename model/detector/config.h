// The detector's configuration: every setting of voxelization, the network stages, anchors, losses, training
// and post-processing, read from a `key = value` text (the same text a checkpoint carries) and validated loudly:
// an unknown key or a value out of range is an error naming the key and what is allowed. Grid sizes are derived
// here, once.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace voxeld {

struct AnchorClass {
  std::string name;  // KITTI class
  double length = 3.9, width = 1.6, height = 1.56;
  double z_centre = -1.0;                  // anchor centre height, LiDAR frame
  double matched = 0.6, unmatched = 0.45;  // BEV IoU: positive at >= matched, negative below unmatched
};

// vfe: VoxelNet's stacked VFE layers, a single one, the hand-crafted BEV maps, or the mean of each voxel's points
// (x, y, z, r; Voxel R-CNN's MeanVFE).
enum class VfeKind { Stacked, Single, HandcraftedBev, Mean };
// backbone_3d: VoxelNet's dense Conv3D layers, none, or sparse convolution (submanifold and strided, Voxel R-CNN
// style).
enum class MiddleKind { Conv3d, None, Sparse };
enum class LossKind { Paper, Focal };
enum class OptimizerKind { Sgd, AdamOneCycle };
// How anchors are scored against boxes when targets are assigned: rotated BEV IoU, or the field's heading-blind
// IoU of axis-aligned boxes, each snapped to the nearer of 0 and 90 degrees (OpenPCDet, mmdetection3d).
enum class AnchorMatch { Rotated, NearestBev };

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
  std::vector<int> middle_channels = {64, 64, 64};  // conv3d: the three Conv3D; sparse: one width a level
  // middle = sparse: level k > 0 starts with a strided conv (stride 2 in z, middle_strides[k] in x and y); every
  // level holds middle_subm submanifold convs besides; middle_out > 0 adds a (3, 1, 1) conv with stride 2 in z to
  // that many channels before height compression (Voxel R-CNN's conv_out).
  std::vector<int> middle_strides = {1, 1, 1};
  int middle_subm = 1;
  int middle_out = 0;
  // backbone_2d (VoxelNet's RPN blocks)
  std::vector<int> rpn_layers = {4, 6, 6};
  std::vector<int> rpn_strides = {2, 2, 2};
  std::vector<int> rpn_filters = {128, 128, 256};
  std::vector<int> rpn_upsample_strides = {1, 2, 4};
  std::vector<int> rpn_upsample_filters = {256, 256, 256};
  // dense_head
  std::vector<AnchorClass> classes = {AnchorClass{"Car"}};
  std::vector<double> anchor_rotations = {0.0, 1.5707963267948966};
  AnchorMatch anchor_match = AnchorMatch::Rotated;  // anchor_match = rotated | nearest_bev
  LossKind loss = LossKind::Paper;
  bool direction_classifier = false;
  double weight_positive = 1.5, weight_negative = 1.0, weight_regression = 1.0, weight_direction = 0.2;
  double focal_alpha = 0.25, focal_gamma = 2.0;
  // Distillation (train --teacher CKPT): the teacher's share of the score targets, the dense head's and the RoI
  // head's confidence: target = (1 - distill_alpha) x the label's + distill_alpha x the teacher models' mean
  // probability on the same augmented batch. 0: no teacher.
  double distill_alpha = 0.0;
  // Training.
  OptimizerKind optimizer = OptimizerKind::Sgd;
  double lr = 0.01;
  int lr_decay_epoch = 15;  // SGD: lr x 0.1 after this epoch (the seed: 0.01 for the first 15 epochs)
  double momentum = 0.9, weight_decay = 1e-4;
  int epochs = 30, batch_size = 2;
  double grad_clip = 10.0;
  // BatchNorm layers normalise with their running statistics and keep them (eval mode while training): fine-tuning
  // with small batches, and training whose result must not depend on how a batch is split (the data-parallel
  // equality test). Default: each batch's own statistics (on each rank its own, see net/data_parallel.h).
  bool freeze_batch_norm = false;
  // Augmentation.
  double aug_object_rotation = 0.3141592653589793;  // U[-a, a] per object
  double aug_object_translation = 1.0;              // N(0, s) per object, x and y
  std::array<double, 2> aug_global_scale = {0.95, 1.05};
  double aug_global_rotation = 0.7853981633974483;  // U[-a, a]
  bool aug_flip = true;                             // mirror y with probability 0.5
  int aug_gt_sampling = 0;                          // ground-truth boxes pasted a frame (0 = off)
  int aug_gt_min_points = 5;
  // Real objects pasted a frame from the object bank (voxeld train --bank): turned about the sensor, stood on the
  // scene's ground, merged along the rays (sim/object_bank.h). 0 = off.
  int aug_bank_objects = 0;
  // Hard negatives pasted a frame from the negative bank (voxeld train --negatives, trees of voxeld mine-negatives):
  // real background a model read as an object, placed as the bank's objects are but with no label, so the anchors
  // over it train as background. 0 = off.
  int aug_negative_objects = 0;
  // Far placement (sim/object_bank.h FarPlacement): this share of the ground-truth and bank objects pasted is moved
  // along its ray to a range drawn up to aug_far_max_range, thinned to the sensor's rays there and to the density
  // real scans have at that range (points falling as range^-aug_far_density_exponent). 0 = off.
  double aug_far_share = 0;
  double aug_far_max_range = 50;
  double aug_far_density_exponent = 3.6;
  // roi_head: the second stage (Voxel R-CNN), on the sparse middle layers' levels.
  bool roi_head = false;
  std::vector<int> roi_levels = {1, 2, 3};        // 1-based sparse levels pooled
  std::vector<int> roi_query_ranges = {2, 2, 2};  // Manhattan range a level, in that level's voxels
  int roi_grid = 6;                               // K: K x K x K grid points a RoI
  int roi_max_neighbours = 16;
  bool roi_max_pool = true;  // false: average pooling
  int roi_mlp = 32;          // width of each level's shared point MLP (two layers)
  std::vector<int> roi_fc = {256, 256};
  double roi_dropout = 0.3;
  int roi_per_frame = 128;  // RoIs sampled a frame in training
  double roi_fg_fraction = 0.5;
  double roi_fg_iou = 0.55;                                 // regressed (foreground) at 3D IoU >= this
  std::array<double, 2> roi_confidence_iou = {0.25, 0.75};  // confidence target 0 at or below, 1 at or above
  double roi_hard_bg_iou = 0.1;
  // A cascade (Cascade R-CNN, CasA): roi_stages RoI heads, each pooling the same backbone levels at the boxes the
  // one before refined, trained with its own regression foreground threshold (stage 1: roi_fg_iou, stage k + 1:
  // roi_stage_fg_iou[k - 1]); detections take the last stage's boxes and the mean of the stages' confidences.
  int roi_stages = 1;
  std::vector<double> roi_stage_fg_iou = {0.65, 0.75};
  // Point-level geometry (detector/roi_point_features.h): each RoI grid cell's point count and mean offset from its
  // centre, beside the pooled voxel features at the RoI head's shared layers.
  bool roi_point_features = false;
  double weight_roi_confidence = 1.0, weight_roi_regression = 1.0, weight_roi_corner = 0.0;  // corner: Voxel R-CNN's
  // Proposals for the second stage: the dense head's boxes, the `pre` best, rotated NMS, the `post` best kept.
  struct Proposals {
    double nms_iou;
    int pre, post;
  };
  Proposals proposals_train{0.8, 9000, 512}, proposals_test{0.7, 2048, 100};
  // Post-processing (of the second stage where there is one).
  double score_threshold = 0.3;
  double nms_iou = 0.1;
  int nms_pre = 1000, nms_post = 100;

  // Derived: voxel grid (nx, ny, nz) and the BEV feature map the head sees.
  std::array<int, 3> grid() const;
  int bev_stride() const;                  // grid cells per BEV-map cell (the sparse levels' x-y strides)
  int feature_stride() const;              // grid cells per feature-map cell
  std::array<int, 2> feature_map() const;  // (ny', nx')

  void validate() const;
  // A lower bound of the RPN's weights (elements), known before anything is built: a checkpoint that holds fewer
  // cannot be this config's.
  uint64_t rpn_weight_lower_bound() const;
};

// A built-in (see builtin_config_names: "kitti_voxelnet", the paper's settings; "cpu_default", trains on SynthKITTI
// on 2 cores; ...) or a file path.
DetectorConfig load_config(const std::string& name_or_path);
DetectorConfig parse_config(const std::string& text, const std::string& source);
std::string format_config(const DetectorConfig& config);
// The config with "key=value" overrides applied through its own text, so every value is parsed and validated as
// in a file; an unknown key or a bad value throws naming the source.
DetectorConfig with_overrides(const DetectorConfig& config, const std::vector<std::string>& key_values,
                              const std::string& source);
std::vector<std::string> builtin_config_names();

}  // namespace voxeld
