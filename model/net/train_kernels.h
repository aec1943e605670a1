// The training path's fused kernels (issue 25): the sparse convolution and Voxel RoI pooling's point MLP and max-pool
// as LibTorch autograd functions with their own backward passes, so a training step never builds the (M, K * Cin)
// neighbourhood gathers or the (pairs, 3 + C) MLP inputs that the autograd modules (the reference) differentiate
// through. Float32 on the CPU, and float64 (the same kernels, uncloned) so that training can be checked against the
// reference over many steps without float32's rounding; the callers keep the reference ops elsewhere. Internal to
// model/net.
#pragma once

#include <torch/torch.h>

#include "net/sparse_ops.h"

namespace voxeld::net {

// Whether the fused training kernels take tensors of this kind (float32 or float64 on the CPU).
bool train_kernels_support(const torch::Tensor& t);

// sparse_conv (features (N, Cin), weight (K, Cin, Cout) -> (M, Cout)) with its own backward: the input gradient is
// the same gather-free pass over the inverse rulebook with the weights transposed, the weight gradient one pass per
// kernel offset over its (input, output) pairs. Cout and Cin <= 128, else sparse_conv.
torch::Tensor sparse_conv_train(const torch::Tensor& features, const torch::Tensor& weight, const Rulebook& rulebook);

// The rulebook turned around: for each input row i and kernel offset k, the output site o reading it there
// (neighbours(o, k) == i), -1 where none. (N, K) int64. Each (i, k) is read by one output at most.
torch::Tensor inverse_neighbours(const torch::Tensor& neighbours, int64_t num_inputs);

// Voxel RoI pooling's point MLP and max-pool (roi_pool with a Linear, ReLU, Linear, ReLU MLP and max_pool) with its
// own backward. The MLP's first layer W1 [rel; f] + b1 is split: voxel_part (N, C) = W1_f f + b1 for every voxel of
// the level (an autograd op of the caller's, so its gradient reaches f, W1 and b1), rel_weight (C, 3) W1's columns
// of the relative position; weight2 (C, C) and bias2 (C) as torch::nn::Linear holds them. query from
// roi_grid_query. -> (G, C), G = R * grid^3, zeros where a grid point has no neighbour. Backward keeps each output
// channel's winning neighbour and recomputes its MLP: the only one its gradient reaches. C in {16, 32}; see
// roi_pool_train_supports.
torch::Tensor roi_pool_train(const torch::Tensor& voxel_part, const torch::Tensor& rel_weight,
                             const torch::Tensor& weight2, const torch::Tensor& bias2, const RoiPoolQuery& query);
bool roi_pool_train_supports(int64_t mlp_width, int64_t max_neighbours);

// The max over each voxel's points: h (P, C) >= 0, voxel_of (P,) int64 in [0, voxels) -> (V, C), zeros for a voxel
// without points; backward sends each (voxel, channel)'s gradient to the first point holding its max.
torch::Tensor voxel_max_train(const torch::Tensor& h, const torch::Tensor& voxel_of, int64_t voxels);

}  // namespace voxeld::net
