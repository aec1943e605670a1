// Sparse 3D convolution and Voxel RoI pooling on LibTorch ops, so autograd differentiates them and the same code
// runs on a CUDA LibTorch (rulebooks and queries are built on the CPU from the integer coordinates; the features
// stay where they are). Internal to model/net.
//
// Sparse convolution with a rulebook as spconv / MinkowskiEngine build it (active coordinates looked up in a hash
// map, or a dense table where the grid is small), stored as a neighbour table: for each output site and kernel
// offset, the input row it reads. The convolution is then one gather of the (M, K * Cin) neighbourhoods and one
// GEMM, which on a CPU beats K gathers, GEMMs and scatters. Submanifold convolution keeps the input's active
// sites; strided ("regular") convolution makes every site its kernel reaches active.
#pragma once

#include <torch/torch.h>

#include <array>
#include <functional>
#include <vector>

namespace voxeld::net {

using Int3 = std::array<int64_t, 3>;  // (z, y, x)

struct SparseVolume {
  torch::Tensor features;  // (N, C) float
  torch::Tensor indices;   // (N, 4) int64 on the CPU: [batch, z, y, x], each site once
  Int3 shape{};            // (D, H, W) of the grid
  int64_t batch_size = 1;
};

struct Rulebook {
  torch::Tensor neighbours;   // (M, K) int64: input row per output site and kernel offset (kz, ky, kx order), -1 none
  torch::Tensor out_indices;  // (M, 4) int64: the output's active sites
  Int3 out_shape{};
  int64_t num_out = 0;
};

// Output sites are the input sites; kernel sides odd, centred.
Rulebook submanifold_rulebook(const torch::Tensor& indices, const Int3& shape, const Int3& kernel);
// Output site o is active when an active input i satisfies i = o * stride - padding + k for a kernel offset k.
Rulebook strided_rulebook(const torch::Tensor& indices, const Int3& shape, const Int3& kernel, const Int3& stride,
                          const Int3& padding);

// (N, Cin) features through weight (K, Cin, Cout) (K = kz * ky * kx) -> (M, Cout).
torch::Tensor sparse_conv(const torch::Tensor& features, const torch::Tensor& weight, const Rulebook& rulebook);

// relu(sparse_conv(features, weight) + bias) for inference on the CPU, without the (M, K * Cin) gather: each
// output site sums W_k^T f over the neighbours that exist. weight (K * Cin, Cout) float, bias (Cout).
torch::Tensor sparse_conv_relu_fused(const torch::Tensor& features, const torch::Tensor& weight,
                                     const torch::Tensor& bias, const Rulebook& rulebook);

// out (M, Cout) = sum over k of W_k^T x[table(o, k)] (rows < 0 read nothing), plus bias where defined, ReLU where
// relu, one pass over the output sites (Cout <= 128): the sparse convolution's forward with table = neighbours, and
// its input gradient with the inverse table and transposed weights (train_kernels.h). weight (K * Cin, Cout) float.
torch::Tensor sparse_conv_gather_free(const torch::Tensor& features, const torch::Tensor& weight,
                                      const torch::Tensor& bias, bool relu, const torch::Tensor& table);

// A dense Conv3d weight (Cout, Cin, kz, ky, kx) as sparse_conv's (K, Cin, Cout), offsets in the same order.
torch::Tensor sparse_weight_from_dense(const torch::Tensor& dense);

// The sparse volume written into a dense (B, C, D, H, W) tensor (zeros elsewhere); differentiable in the features.
torch::Tensor to_dense(const SparseVolume& volume);

// Voxel RoI pooling (Voxel R-CNN): each RoI divided into grid x grid x grid points; each point gathers up to
// max_neighbours non-empty voxels within Manhattan distance query_range (in voxel index space, around the voxel
// holding the point); each neighbour's [relative position (3), feature (C)] goes through a shared MLP; the
// neighbours are max- or average-pooled. Points with no neighbour give zeros.
struct RoiPoolParams {
  int grid = 6;
  int query_range = 2;
  int max_neighbours = 16;
  bool max_pool = true;                // false: average
  std::array<double, 3> voxel_size{};  // (x, y, z) metres of one voxel of this volume
  std::array<double, 3> origin{};      // (x, y, z) of the grid's corner
};
struct RoiPoolQuery {
  torch::Tensor neighbour_rows;  // (G, max_neighbours) int64: voxel rows, -1 where empty; G = R * grid^3
  torch::Tensor relative;        // (G, max_neighbours, 3) float: neighbour voxel centre minus grid point, metres
};
// rois: (R, 7) [x, y, z, dx, dy, dz, heading] in the LiDAR frame; roi_batch: (R,) int64.
RoiPoolQuery roi_grid_query(const SparseVolume& volume, const torch::Tensor& rois, const torch::Tensor& roi_batch,
                            const RoiPoolParams& params);
// The per-neighbour MLP (Linear, ReLU, Linear, ReLU) of Voxel RoI pooling prepared for inference: its first layer
// W1 [rel; f] + b1 split as (W1_f f + b1) + W1_rel rel, so the feature part is one GEMM over the level's voxels
// rather than one a (grid point, neighbour) pair.
struct RoiPointMlp {
  torch::Tensor voxel_part;  // (N, Cmlp) float: W1_f f + b1 of each voxel of the level
  torch::Tensor rel_weight;  // (Cmlp, 3): W1's columns of the relative position
  torch::Tensor weight2;     // (Cmlp, Cmlp), as torch::nn::Linear holds it
  torch::Tensor bias2;       // (Cmlp)
};
// roi_grid_query, the MLP and the pooling of roi_pool in one pass on the CPU, without autograd and without the
// (G, M) tables: each grid point's neighbours go through the MLP as they are found. Writes the (R, grid^3, Cmlp)
// result into out (R, grid^3, columns, contiguous float) at columns [column, column + Cmlp).
void roi_pool_fused(const SparseVolume& volume, const torch::Tensor& rois, const torch::Tensor& roi_batch,
                    const RoiPoolParams& params, const RoiPointMlp& mlp, torch::Tensor& out, int64_t column);
// -> (R, grid^3, Cmlp); mlp maps (.., 3 + C) -> (.., Cmlp).
torch::Tensor roi_pool(const SparseVolume& volume, const RoiPoolQuery& query, const RoiPoolParams& params,
                       const std::function<torch::Tensor(const torch::Tensor&)>& mlp, int64_t num_rois);

}  // namespace voxeld::net
