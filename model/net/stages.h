// The network's stages as LibTorch modules, and the typed structs passed between them. Internal to model/net:
// only detector.cpp and trainer.cpp include LibTorch.
#pragma once

#include <torch/torch.h>

#include "detector/config.h"
#include "detector/voxelizer.h"
#include "net/detector.h"
#include "net/sparse_ops.h"

namespace voxeld::net {

// A batch of voxelized clouds.
struct VoxelBatch {
  torch::Tensor features;  // (V, T, 7) float: [x, y, z, r, x - cx, y - cy, z - cz]
  torch::Tensor mask;      // (V, T, 1) float: 1 for a real point, 0 for padding
  torch::Tensor coords;    // (V, 4) int64: [batch, z, y, x]
  torch::Tensor bev;       // (B, nz + 2, ny, nx) hand-crafted maps, only for vfe = bev_handcrafted
  int batch_size = 0;
};
VoxelBatch make_voxel_batch(const std::vector<Voxels>& voxels, const DetectorConfig& config);

struct VfeOutput {
  torch::Tensor voxel_features;  // (V, C)
};
struct Backbone3dOutput {
  torch::Tensor volume;              // (B, C', D', ny, nx)
  std::vector<SparseVolume> levels;  // middle = sparse: each scale's active voxels (for Voxel RoI pooling)
};
struct BevMap {
  torch::Tensor map;  // (B, C' * D', ny, nx)
};
struct Backbone2dOutput {
  torch::Tensor features;  // (B, sum of rpn_upsample_filters, H', W')
};
struct HeadOutput {
  torch::Tensor cls;  // (B, N) logits, N = H' * W' * A in anchor order
  torch::Tensor reg;  // (B, N, 7) residuals
  torch::Tensor dir;  // (B, N, 2) direction logits; undefined without a direction classifier
};

// One VFE layer: a shared linear + BN + ReLU to C/2 a point, the max over the voxel concatenated back -> C.
struct VfeLayerImpl : torch::nn::Module {
  VfeLayerImpl(int in, int out);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& mask);  // (V, T, in) -> (V, T, out)
  torch::nn::Linear linear{nullptr};
  torch::nn::BatchNorm1d norm{nullptr};
};
TORCH_MODULE(VfeLayer);

// Stacked (or single) VFE layers, then a final linear layer max-pooled into one feature a voxel.
struct VoxelFeatureEncoderImpl : torch::nn::Module {
  explicit VoxelFeatureEncoderImpl(const DetectorConfig& c);
  VfeOutput forward(const VoxelBatch& batch);
  torch::nn::ModuleList layers;
  torch::nn::Linear final_linear{nullptr};
  torch::nn::BatchNorm1d final_norm{nullptr};
  int out_channels = 0;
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

// VoxelNet's middle layers: three Conv3D (strides 2, 1, 2 in z), on the voxel features scattered densely.
struct MiddleConv3dImpl : torch::nn::Module {
  MiddleConv3dImpl(const DetectorConfig& c, int in_channels);
  Backbone3dOutput forward(const VfeOutput& vfe, const VoxelBatch& batch);
  torch::nn::Sequential convs;
  std::array<int, 3> grid;
  int in_channels;
  int out_channels = 0, out_depth = 0;
};
TORCH_MODULE(MiddleConv3d);

// Sparse middle layers (middle = sparse), Voxel R-CNN style with the x-y resolution kept for the BEV head: a
// submanifold 3x3x3 conv, then twice a strided conv (stride 2 in z) and a submanifold conv; BN and ReLU after each.
// The last level is written densely and its height folded into channels (height compression) by map_to_bev.
struct SparseConvBlockImpl : torch::nn::Module {
  SparseConvBlockImpl(int in, int out);
  torch::Tensor forward(const torch::Tensor& features, const Rulebook& rulebook);  // (N, in) -> (M, out)
  torch::Tensor weight;                                                            // (27, in, out)
  torch::nn::BatchNorm1d norm{nullptr};
};
TORCH_MODULE(SparseConvBlock);

struct MiddleSparseImpl : torch::nn::Module {
  MiddleSparseImpl(const DetectorConfig& c, int in_channels);
  Backbone3dOutput forward(const VfeOutput& vfe, const VoxelBatch& batch);
  SparseConvBlock conv_input{nullptr}, down1{nullptr}, conv1{nullptr}, down2{nullptr}, conv2{nullptr};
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
  torch::nn::Conv2d cls{nullptr}, reg{nullptr}, dir{nullptr};
  int per_location;
};
TORCH_MODULE(DenseHead);

// The whole first stage.
struct VoxelNetImpl : torch::nn::Module {
  VoxelNetImpl(const DetectorConfig& c, int anchors_per_location);
  HeadOutput forward(const VoxelBatch& batch, std::array<double, 4>* stage_ms = nullptr);
  DetectorConfig config;
  VoxelFeatureEncoder vfe{nullptr};
  MiddleConv3d backbone_3d{nullptr};         // middle = conv3d or none
  MiddleSparse backbone_3d_sparse{nullptr};  // middle = sparse (registered as "backbone_3d" too)
  Backbone2d backbone_2d{nullptr};
  DenseHead dense_head{nullptr};
};
TORCH_MODULE(VoxelNet);

// Targets of a batch, as tensors.
struct TargetBatch {
  torch::Tensor labels;      // (B, N) int64: 1 positive, 0 negative, -1 ignored
  torch::Tensor regression;  // (B, N, 7)
  torch::Tensor direction;   // (B, N) int64, -1 where not positive
};
TargetBatch make_target_batch(const std::vector<AnchorTargets>& targets);

struct Losses {
  torch::Tensor total;
  double positive_cls = 0, negative_cls = 0, regression = 0, direction = 0;
  int positives = 0;
};
// The seed's loss (1.5 x mean BCE over positives + 1.0 x mean BCE over negatives + mean SmoothL1 over positives),
// or focal loss; plus the direction classifier's cross entropy where enabled.
Losses compute_losses(const DetectorConfig& c, const HeadOutput& out, const TargetBatch& t);

// Scores, the nms_pre best above the threshold, decoded, direction-resolved, rotated NMS.
std::vector<Detection> decode_detections(const DetectorConfig& c, const AnchorSet& anchors, const HeadOutput& out,
                                         int64_t batch_index);

}  // namespace voxeld::net

namespace voxeld {

struct Detector::Impl {
  DetectorConfig config;
  AnchorSet anchors;
  Voxelizer voxelizer;
  net::VoxelNet network{nullptr};
  int last_voxels = 0;
  explicit Impl(const DetectorConfig& c) : config(c), anchors(make_anchors(c)), voxelizer(c) {
    network = net::VoxelNet(c, anchors.per_location);
  }
};

}  // namespace voxeld
