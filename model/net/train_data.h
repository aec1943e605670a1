// What training reads and feeds the step, torch-free: the frames of each tree, the banks of real objects and hard
// negatives that augmentation pastes, each epoch's shard of frames for a rank, and the queue of prepared batches
// between the producer thread (augmentation, voxelization, targets) and the step.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <mutex>
#include <string>
#include <vector>

#include "detector/sample.h"
#include "detector/voxelizer.h"
#include "net/trainer.h"

namespace voxeld::train {

// The frame ids of a TrainData: its ImageSets split where the file exists, else every frame; capped.
std::vector<std::string> split_ids(const TrainData& d, const KittiIndex& index);

struct LoadedFrames {
  std::vector<Sample> samples;
  std::vector<KittiFrame> frames;  // kept for validation (labels, calib, image size); points dropped
};
LoadedFrames load_frames(const std::vector<TrainData>& data, const DetectorConfig& config, bool keep_frames);

// The labelled objects of the trees of each of the config's classes (--bank: real objects; --negatives: the false
// positives voxeld mine-negatives labelled), and the ground of every sample, where pasted objects stand.
sim::ObjectBank load_object_bank(const std::vector<TrainData>& trees, const DetectorConfig& config);
void fit_grounds(std::vector<Sample>& samples);

// An epoch's frames for one rank, as torch's DistributedSampler deals them: one seeded shuffle on every rank,
// padded with its first frames to a multiple of the world size, every world_size-th from the rank's own offset.
// Entry j is the frame at global position j * world_size + rank; with one rank, the shuffle itself.
std::vector<size_t> epoch_shard(size_t frames, uint64_t seed, int epoch, int world_size, int rank);

// A batch ready for the network: voxels and targets of each sample (built off the main thread).
struct PreparedBatch {
  std::vector<Voxels> voxels;
  std::vector<AnchorTargets> targets;
  std::vector<std::vector<GroundTruth>> gt;  // after augmentation: the second stage samples its RoIs against these
  std::vector<uint64_t> keys;  // each sample's place in the epoch's global order: the key of its random streams
  long step = 0;
  bool end = false;
};

// Bounded: the producer stays a few batches ahead of the step.
class BatchQueue {
 public:
  explicit BatchQueue(size_t capacity) : capacity_(capacity) {}
  void push(PreparedBatch b);
  PreparedBatch pop();
  void close();  // the producer's next push returns at once

 private:
  size_t capacity_;
  std::deque<PreparedBatch> queue_;
  std::mutex mutex_;
  std::condition_variable not_full_, not_empty_;
  bool closed_ = false;
};

}  // namespace voxeld::train
