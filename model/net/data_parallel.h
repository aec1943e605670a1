// Data-parallel training over LibTorch's c10d, as torch.distributed does it: a TCPStore rendezvous (rank 0 serves
// it) and a Gloo process group (the only backend of a CPU LibTorch; NCCL is for CUDA builds, see README).
//
// How a step stays the step of one process at the whole global batch:
//   - every rank starts from rank 0's weights and buffers (broadcast once);
//   - the losses divide by counts summed over the ranks (anchors' positives and negatives, RoIs, foreground RoIs;
//     sum() below), so each rank's loss is its share of the global batch's loss and the SUM of the ranks' gradients
//     is the global batch's gradient (sum_gradients: flattened into buckets, each bucket one all-reduce);
//   - clipping and the optimiser step then run on identical gradients on every rank, so the weights stay identical.
// BatchNorm: each rank normalises with its own batch's statistics (as torch DDP without SyncBatchNorm): the sparse
// layers' statistics come from tens of thousands of voxels even at one frame a rank, and synchronising them would
// cost two all-reduces a layer in forward and backward. Rank 0's running statistics are the ones checkpointed.
// `freeze_batch_norm = true` removes the batch from BatchNorm altogether, which makes N ranks at batch B equal one
// process at batch N x B to rounding (tests/unit/data_parallel_test.cpp).
#pragma once

#include <torch/torch.h>

#include <memory>
#include <vector>

#include "net/distributed.h"

namespace voxeld::net {

class DataParallel {
 public:
  // Rendezvous and process group; waits at most options.timeout_seconds for every rank to arrive. Throws
  // voxeld::Error naming the address and what failed.
  explicit DataParallel(const DistributedOptions& options);
  ~DataParallel();
  DataParallel(const DataParallel&) = delete;
  DataParallel& operator=(const DataParallel&) = delete;

  int rank() const;
  int world_size() const;

  // Rank 0's values copied into every rank's tensors (in place; float or integer, any shapes).
  void broadcast(const std::vector<torch::Tensor>& tensors);
  // The element-wise sum over the ranks of a few numbers (loss normalisers, loss components, stop requests).
  std::vector<double> sum(const std::vector<double>& values);
  // Each parameter's gradient replaced by its sum over the ranks. A gradient that is undefined on some ranks counts
  // as zeros there; one undefined on every rank stays undefined (the optimiser skips it, as in one process).
  // `also` (the step's losses, a stop request) is summed in the same small all-reduce that finds which gradients
  // exist, saving a round trip a step; returns its sums.
  std::vector<double> sum_gradients(const std::vector<torch::Tensor>& parameters, const std::vector<double>& also = {});

  struct Stats {
    double seconds = 0;               // spent in collectives since the last reset (waiting for peers included)
    int64_t gradient_bytes_step = 0;  // gradient bytes a step all-reduces (the last step's)
    int buckets_step = 0;
  };
  const Stats& stats() const;
  void reset_stats();

  static constexpr int64_t kBucketBytes = 4 << 20;  // per all-reduce: large enough to amortise latency

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace voxeld::net
