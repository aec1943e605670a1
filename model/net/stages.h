// The network's stages as LibTorch modules, and the typed structs passed between them. Internal to model/net:
// only model/net/*.cpp include LibTorch.
#pragma once

#include <torch/torch.h>

#include <functional>
#include <memory>

#include "detector/config.h"
#include "detector/voxelizer.h"
#include "net/detector.h"
#include "net/roi_head.h"
#include "net/sparse_ops.h"

namespace voxeld::net {

class InferencePlan;

// BatchNorm momentum: PyTorch's default; running statistics settle within a few dozen steps, which short CPU runs
// need (OpenPCDet's 0.01 takes ~500 steps, and an eval-mode network is wrong until then).
constexpr double kBatchNormMomentum = 0.1;

// A batch of voxelized clouds.
struct VoxelBatch {
  torch::Tensor features;  // (V, T, 7) float: [x, y, z, r, x - cx, y - cy, z - cz]
  torch::Tensor mask;      // (V, T, 1) float: 1 for a real point, 0 for padding
  torch::Tensor coords;    // (V, 4) int64: [batch, z, y, x]
  torch::Tensor bev;       // (B, nz + 2, ny, nx) hand-crafted maps, only for vfe = bev_handcrafted
  int batch_size = 0;
  // Features, mask and maps onto the device as the type; coords stay where they are read: the CPU.
  VoxelBatch to(const torch::Device& device, torch::ScalarType type = torch::kFloat32) const;
};
VoxelBatch make_voxel_batch(const std::vector<Voxels>& voxels, const DetectorConfig& config);

struct VfeOutput {
  torch::Tensor voxel_features;  // (V, C)
};
struct Backbone3dOutput {
  torch::Tensor volume;              // (B, C', D', ny / s, nx / s), s = bev_stride
  std::vector<SparseVolume> levels;  // each level's non-empty voxels (for Voxel RoI pooling; with roi_head or sparse)
};
struct BevMap {
  torch::Tensor map;  // (B, C' * D', ny, nx)
};
struct Backbone2dOutput {
  torch::Tensor features;  // (B, sum of rpn_upsample_filters, H', W')
};
struct DenseHeadImpl;
struct HeadOutput {
  torch::Tensor cls;  // (B, N) logits, N = H' * W' * A in anchor order
  torch::Tensor reg;  // (B, N, 7) residuals; undefined where `lazy` gives them
  torch::Tensor dir;  // (B, N, 2) direction logits; undefined without a direction classifier or with `lazy`
  // The inference plan's head (DenseHeadImpl::classify): the residuals and direction logits are computed only for
  // the anchors that decoding reads, from these features and the head's weights (most anchors never pass the
  // score cut: 98,304 of them on the three-class model's 0.4 m grid).
  torch::Tensor features;  // (B, C, H', W'), with lazy
  const DenseHeadImpl* lazy = nullptr;
};

// One VFE layer: a shared linear + BN + ReLU to C/2 a point, the max over the voxel concatenated back -> C.
struct VfeLayerImpl : torch::nn::Module {
  VfeLayerImpl(int in, int out);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& mask);  // (V, T, in) -> (V, T, out)
  torch::nn::Linear linear{nullptr};
  torch::nn::BatchNorm1d norm{nullptr};
};
TORCH_MODULE(VfeLayer);

// Stacked (or single) VFE layers, then a final linear layer max-pooled into one feature a voxel; or (vfe = mean)
// the mean of the voxel's points' x, y, z, r.
struct VoxelFeatureEncoderImpl : torch::nn::Module {
  explicit VoxelFeatureEncoderImpl(const DetectorConfig& c);
  VfeOutput forward(const VoxelBatch& batch);
  // The same layers on the real points alone, (P, C) instead of the (V, T, C) padded table, with each BatchNorm's
  // statistics those of the table (the padding's rows are zeros after the bias-free linear layers). What training
  // runs with fused_training while autograd records; the same values and gradients as forward.
  VfeOutput forward_points(const VoxelBatch& batch);
  torch::nn::ModuleList layers;
  torch::nn::Linear final_linear{nullptr};
  torch::nn::BatchNorm1d final_norm{nullptr};
  int out_channels = 0;
  bool mean = false;
  bool fused_training = false;
};
TORCH_MODULE(VoxelFeatureEncoder);

// A Conv3D with a 3 x 3 x 3 kernel computed as one Conv2d over depth windows folded into channels: LibTorch
// 1.13's CPU Conv3d leaves oneDNN for shallow inputs (depth 2-4 ran 10-20x slower than depth 8 in our
// measurements), and VoxelNet's middle layers are shallow. Same weights, same result as Conv3d.
struct FoldedConv3dImpl : torch::nn::Module {
  FoldedConv3dImpl(int in, int out, int stride_z, int pad_z);
  torch::Tensor forward(const torch::Tensor& x);  // (B, Cin, D, H, W) -> (B, Cout, D', H, W)
  torch::Tensor weight;                           // (Cout, Cin, 3, 3, 3), as torch::nn::Conv3d holds it
  int stride_z, pad_z;
};
TORCH_MODULE(FoldedConv3d);

// VoxelNet's middle layers: three Conv3D (strides 2, 1, 2 in z), on the voxel features scattered densely. With
// keep_levels, each layer's output at the sites holding points (their z mapped through the layer) is kept as a
// sparse level for RoI pooling.
struct MiddleConv3dImpl : torch::nn::Module {
  MiddleConv3dImpl(const DetectorConfig& c, int in_channels);
  Backbone3dOutput forward(const VfeOutput& vfe, const VoxelBatch& batch);
  torch::nn::Sequential convs;
  std::array<int, 3> grid;
  int in_channels;
  int out_channels = 0, out_depth = 0;
  bool keep_levels = false;
};
TORCH_MODULE(MiddleConv3d);

// Sparse middle layers (middle = sparse), as Voxel R-CNN's backbone: level 1 a submanifold 3x3x3 conv on the voxels
// (and middle_subm - 1 more); each later level a strided 3x3x3 conv (stride 2 in z, middle_strides in x and y)
// and middle_subm submanifold convs; BN and ReLU after each. middle_out > 0 adds conv_out, a (3, 1, 1) conv with
// stride 2 in z. The last volume is written densely and its height folded into channels by map_to_bev.
struct SparseConvBlockImpl : torch::nn::Module {
  SparseConvBlockImpl(int in, int out, int kernel_volume = 27);
  torch::Tensor forward(const torch::Tensor& features, const Rulebook& rulebook);  // (N, in) -> (M, out)
  torch::Tensor weight;                                                            // (K, in, out)
  torch::nn::BatchNorm1d norm{nullptr};
  bool fused_training = false;  // the convolution through sparse_conv_train while autograd records
};
TORCH_MODULE(SparseConvBlock);

struct MiddleSparseImpl : torch::nn::Module {
  MiddleSparseImpl(const DetectorConfig& c, int in_channels);
  Backbone3dOutput forward(const VfeOutput& vfe, const VoxelBatch& batch);
  // The same with each block run by run_block(level, index in the level, features, rulebook); level ==
  // levels.size() is conv_out. The inference plan runs its folded blocks through it.
  using BlockFn = std::function<torch::Tensor(size_t, size_t, const torch::Tensor&, const Rulebook&)>;
  Backbone3dOutput forward_with(const VfeOutput& vfe, const VoxelBatch& batch, const BlockFn& run_block);
  std::vector<torch::nn::ModuleList> levels;  // registered as conv1, conv2, ...: [strided,] submanifold...
  SparseConvBlock conv_out{nullptr};
  std::vector<int> strides;
  std::array<int, 3> grid;
  int out_channels = 0, out_depth = 0;
};
TORCH_MODULE(MiddleSparse);

// VoxelNet's RPN blocks: strided 3x3 conv stacks, each upsampled by a deconvolution to one resolution, concatenated.
struct Backbone2dImpl : torch::nn::Module {
  Backbone2dImpl(const DetectorConfig& c, int in_channels);
  Backbone2dOutput forward(const BevMap& bev);
  torch::nn::ModuleList blocks, deblocks;
  int out_channels = 0;
};
TORCH_MODULE(Backbone2d);

struct DenseHeadImpl : torch::nn::Module {
  DenseHeadImpl(const DetectorConfig& c, int in_channels, int anchors_per_location);
  HeadOutput forward(const Backbone2dOutput& features);
  // The classification alone, the rest left to regress_at (HeadOutput::lazy); inference only.
  HeadOutput classify(const Backbone2dOutput& features) const;
  // The residuals (n, 7) and direction bins (n; 0 or 1, where dir is given and the head has a direction classifier)
  // of anchors[0..n) of frame b, as forward's reg and dir would hold them.
  void regress_at(const HeadOutput& out, int64_t b, const std::vector<int64_t>& anchors, float* reg7,
                  int64_t* dir_bin) const;
  torch::nn::Conv2d cls{nullptr}, reg{nullptr}, dir{nullptr};
  int per_location;
};
TORCH_MODULE(DenseHead);

struct FirstStageOutput {
  HeadOutput head;
  std::vector<SparseVolume> levels;  // the 3D levels the RoI head pools from (roi_head = true), else empty
  torch::Tensor points;              // (P, 4) float32 CPU [frame, x, y, z] of the voxels' points, roi_point_features
};

// The whole network: the first stage, and the RoI head where the config has one (run by second_stage).
struct VoxelNetImpl : torch::nn::Module {
  VoxelNetImpl(const DetectorConfig& c, int anchors_per_location);
  // stage_ms: vfe, backbone_3d, backbone_2d, dense_head.
  FirstStageOutput forward(const VoxelBatch& batch, std::array<double, 4>* stage_ms = nullptr);
  // The same with the vfe, backbone_3d, backbone_2d and dense_head stages given (the inference plan's folded ones;
  // its head classifies only, HeadOutput::lazy); map_to_bev, the kept levels and the timing are forward's.
  struct Stages {
    std::function<VfeOutput(const VoxelBatch&)> vfe;
    std::function<Backbone3dOutput(const VfeOutput&, const VoxelBatch&)> backbone_3d;
    std::function<Backbone2dOutput(const BevMap&)> backbone_2d;
    std::function<HeadOutput(const Backbone2dOutput&)> dense_head;
  };
  FirstStageOutput forward_with(const VoxelBatch& batch, std::array<double, 4>* stage_ms, const Stages& stages);
  // The RoI head of stage `stage` (0: roi_head; k > 0: roi_cascade[k - 1]) on the kept levels: rois (R, 7),
  // roi_batch (R,) int64.
  RoiHeadOutput second_stage(const FirstStageOutput& first, const torch::Tensor& rois, const torch::Tensor& roi_batch,
                             size_t stage = 0);
  size_t roi_stage_count() const;  // 0 without a RoI head, else config.roi_stages
  RoiHeadImpl& roi_stage(size_t stage);
  // Training through the fused kernels (train_kernels.h) where they apply, while autograd records; off, every
  // stage is its autograd modules (the reference).
  void set_fused_training(bool on);
  DetectorConfig config;
  VoxelFeatureEncoder vfe{nullptr};
  MiddleConv3d backbone_3d{nullptr};         // middle = conv3d or none
  MiddleSparse backbone_3d_sparse{nullptr};  // middle = sparse (registered as "backbone_3d" too)
  Backbone2d backbone_2d{nullptr};
  DenseHead dense_head{nullptr};
  RoiHead roi_head{nullptr};  // roi_head = true
  // The cascade's later stages (roi_stages > 1), each a RoiHead like roi_head.
  torch::nn::ModuleList roi_cascade{nullptr};
};
TORCH_MODULE(VoxelNet);

// The RoI head's view of the middle layers' levels: channels, voxel size, query range and grid origin of each.
std::vector<RoiLevel> roi_levels_of(const DetectorConfig& c);

// Targets of a batch, as tensors.
struct TargetBatch {
  torch::Tensor labels;      // (B, N) int64: 1 positive, 0 negative, -1 ignored
  torch::Tensor regression;  // (B, N, 7)
  torch::Tensor direction;   // (B, N) int64, -1 where not positive
  TargetBatch to(const torch::Device& device,
                 torch::ScalarType type = torch::kFloat32) const;  // regression as the type
};
TargetBatch make_target_batch(const std::vector<AnchorTargets>& targets);

struct Losses {
  torch::Tensor total;
  double positive_cls = 0, negative_cls = 0, regression = 0, direction = 0;
  double roi_confidence = 0, roi_regression = 0;  // the second stage's, added by add_second_stage
  int positives = 0;
};
// Sums a few counts over the ranks of a data-parallel run (net/data_parallel.h). Empty: one process, the batch's
// own counts. Every rank calls it at the same points of a step, whatever its batch holds.
using CountSum = std::function<std::vector<double>(const std::vector<double>&)>;

// A distilled run's teacher (train --teacher, config.distill_alpha): its models (a checkpoint's, an ensemble's
// members) read the student's own augmented batch in eval mode, without gradient; the losses blend each score
// target with their mean probability: the dense head's anchors' and the RoI head's confidences on the student's
// RoIs (Hinton et al.'s soft targets), the student's config.distill_alpha their share. Boxes keep their labels'
// targets.
struct Teacher {
  std::vector<VoxelNetImpl*> models;
  // Each model's inference plan (folded BatchNorm, fused RoI pooling: 10x the reference RoI head), built at the
  // first batch where the plan supports the model (float32 on the CPU); else its modules run.
  std::vector<std::shared_ptr<const InferencePlan>> plans;
  // Set by observe():
  std::vector<FirstStageOutput> first;  // each model's first stage on the batch
  torch::Tensor scores;                 // (B, N) the dense heads' mean probability, the student's anchor order
  void observe(const VoxelBatch& batch);
  // (R,) the models' first RoI heads' mean confidence (a probability) on rois (R, 7), roi_batch (R,).
  torch::Tensor roi_confidence(const torch::Tensor& rois, const torch::Tensor& roi_batch);
};

// The seed's loss (1.5 x mean BCE over positives + 1.0 x mean BCE over negatives + mean SmoothL1 over positives),
// or focal loss; plus the direction classifier's cross entropy where enabled. The means divide by the batch's
// counts of positive and negative anchors (by the global batch's, summed by `sum`, in data-parallel training).
// With a teacher (observed on this batch), each anchor's target is (1 - a) x its label + a x the teacher's
// probability (a = c.distill_alpha), and the focal loss's weight |target - p|^gamma (Generalized Focal Loss's quality
// focal loss, which is the focal loss at targets 0 and 1).
Losses compute_losses(const DetectorConfig& c, const HeadOutput& out, const TargetBatch& t, const CountSum& sum = {},
                      const Teacher* teacher = nullptr);

// Scores, the nms_pre best above the threshold, decoded, direction-resolved, rotated NMS.
std::vector<Detection> decode_detections(const DetectorConfig& c, const AnchorSet& anchors, const HeadOutput& out,
                                         int64_t batch_index);

// The second stage's proposals of one frame: the dense head's boxes (no score threshold), the `pre` best,
// rotated NMS at nms_iou, the `post` best kept.
std::vector<Detection> proposals_of(const DetectorConfig& c, const AnchorSet& anchors, const HeadOutput& out,
                                    int64_t batch_index, const DetectorConfig::Proposals& settings);

// Proposals as RoIs: (R, 7) boxes and (R,) int64 frame indices.
struct RoiBatch {
  torch::Tensor rois, batch;
};
RoiBatch roi_batch_of(const std::vector<std::vector<Box3D>>& rois_per_frame);

// The refined detections of one frame: each RoI's box decoded from its residuals, scored by its IoU-guided
// confidence, score threshold, rotated NMS, nms_post kept; classes are the proposals'.
std::vector<Detection> refine_detections(const DetectorConfig& c, const std::vector<Detection>& proposals,
                                         const RoiHeadOutput& out, int64_t first_row);

// A frame's ground truth for the second stage: the boxes of the config's classes, and the ignored ones (Van for
// Car, uncertain pseudo-labels) near which no background RoI is drawn.
struct FrameBoxes {
  std::vector<Box3D> objects, ignored;
};
// The second stage's training loss on a batch: RoIs sampled from each frame's proposals and ground truth; in a
// cascade each later stage trains on every box the stage before refined (roi_targets_of at its own threshold), and
// the stages' losses add up. frame_rngs: one random stream a frame (its RoI sampling).
RoiLosses second_stage_losses(VoxelNetImpl& network, const AnchorSet& anchors, const FirstStageOutput& first,
                              const std::vector<FrameBoxes>& gt_boxes, std::vector<sim::Rng>& frame_rngs,
                              const CountSum& sum = {}, Teacher* teacher = nullptr);
// Its two parts: each frame's RoIs sampled from its proposals and ground truth, and the loss on given RoIs (which
// lets a check train two paths on the same RoIs, where the last bits of a proposal's score decide the sample).
std::vector<std::vector<RoiTarget>> sample_rois(const DetectorConfig& c, const AnchorSet& anchors,
                                                const FirstStageOutput& first, const std::vector<FrameBoxes>& gt_boxes,
                                                std::vector<sim::Rng>& frame_rngs);
RoiLosses second_stage_losses(VoxelNetImpl& network, const FirstStageOutput& first,
                              const std::vector<std::vector<RoiTarget>>& rois, const std::vector<FrameBoxes>& gt_boxes,
                              const CountSum& sum = {}, Teacher* teacher = nullptr);
// A cascade's next RoIs: each stage-`stage` RoI's box refined by its residuals (out.residual, (R, 7), in the order
// of `rois` frame by frame), with its targets against the frame's ground truth at stage `stage + 1`'s threshold.
std::vector<std::vector<RoiTarget>> next_stage_targets(const DetectorConfig& c, size_t stage,
                                                       const std::vector<std::vector<RoiTarget>>& rois,
                                                       const RoiHeadOutput& out,
                                                       const std::vector<FrameBoxes>& gt_boxes);
// The refined detections of a cascade: the later stages run on the boxes each one before refined (`run` is the
// reference modules' second_stage or the inference plan's); returns the last stage's output with each proposal's
// box set to the box that stage refined, its confidence the logit of the stages' mean confidence, so that
// refine_detections reads it as one head's.
using RoiStageRunner = std::function<RoiHeadOutput(const torch::Tensor& rois, const torch::Tensor& batch, size_t)>;
RoiHeadOutput run_cascade(size_t stages, std::vector<std::vector<Detection>>& proposals, RoiHeadOutput first,
                          const RoiStageRunner& run);
// Both stages' loss of a batch: compute_losses, plus second_stage_losses where the config has a RoI head.
Losses detector_losses(VoxelNetImpl& network, const AnchorSet& anchors, const FirstStageOutput& out,
                       const TargetBatch& targets, const std::vector<FrameBoxes>& gt_boxes,
                       std::vector<sim::Rng>& frame_rngs, const CountSum& sum = {}, Teacher* teacher = nullptr);
// Each frame's ground truth split into the config's classes and ignored boxes.
std::vector<FrameBoxes> class_boxes(const std::vector<std::vector<GroundTruth>>& gt);

}  // namespace voxeld::net

namespace voxeld {

struct Detector::Impl {
  DetectorConfig config;
  torch::Device device = torch::kCPU;
  std::shared_ptr<net::InferencePlan> plan;  // built on the first detection, again after the weights change
  AnchorSet anchors;
  Voxelizer voxelizer;
  net::VoxelNet network{nullptr};
  int last_voxels = 0;
  // An ensemble (Detector::ensemble): the models detecting beside this one, their boxes fused with its own.
  std::vector<std::unique_ptr<Detector>> partners;
  explicit Impl(const DetectorConfig& c) : config(c), anchors(make_anchors(c)), voxelizer(c) {
    network = net::VoxelNet(c, anchors.per_location);
  }
};

}  // namespace voxeld
