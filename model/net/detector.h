// The VoxelNet detector, torch-free at its interface: LibTorch stays inside model/net/*.cpp. The stages are named
// as OpenPCDet names them and pass typed structs (net/stages.h):
//   voxelize -> vfe -> backbone_3d (middle layers) -> map_to_bev -> backbone_2d (RPN blocks) -> dense_head
//   -> post-processing (decode, score threshold, rotated NMS);
// with roi_head: dense_head -> proposals (top-K after rotated NMS) -> roi_head (Voxel RoI pooling from the 3D
//   levels, refinement) -> final score threshold and NMS.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "detector/config.h"
#include "detector/detection.h"
#include "detector/targets.h"
#include "io/point_cloud.h"

namespace voxeld {

struct CheckpointArchive;  // io/torch_pickle.h

// Milliseconds spent in each stage of one detect() call; roi_head is 0 without a second stage. postprocess holds
// the decoding and NMS of both stages (proposals and final boxes).
struct StageTimes {
  double voxelize = 0, vfe = 0, backbone_3d = 0, backbone_2d = 0, dense_head = 0, roi_head = 0, postprocess = 0;
  double total() const { return voxelize + vfe + backbone_3d + backbone_2d + dense_head + roi_head + postprocess; }
  StageTimes& operator+=(const StageTimes& o) {
    voxelize += o.voxelize, vfe += o.vfe, backbone_3d += o.backbone_3d, backbone_2d += o.backbone_2d;
    dense_head += o.dense_head, roi_head += o.roi_head, postprocess += o.postprocess;
    return *this;
  }
};

// Per-call post-processing settings; a negative value keeps the model's own.
struct DetectOptions {
  double score_threshold = -1;    // candidates scoring below this are dropped before NMS
  double nms_iou = -1;            // rotated BEV IoU above which the lower-scoring box is suppressed
  bool first_stage_only = false;  // a two-stage model: the dense head's own boxes, the RoI head skipped
  // The autograd modules as training runs them, instead of the inference plan (BatchNorm folded, fused VFE and
  // RoI pooling: net/inference.h). The same detections within float rounding; the baseline of that test.
  bool reference = false;
  // Test-time flip: the cloud and its mirror image (y -> -y) in one batch, their boxes fused
  // (detector/box_fusion.h); each view runs at half the score threshold, the threshold applies to the fused score.
  bool test_time_flip = false;
};

// What a checkpoint says about itself besides its weights.
struct CheckpointMeta {
  int epoch = 0;       // epochs completed
  long step = 0;       // optimiser steps taken
  std::string notes;   // free text: data, metrics, command (a model card's source)
  int world_size = 1;  // ranks of the data-parallel run: its step count and data order depend on it
};

constexpr int kCheckpointFormatVersion = 1;          // one model
constexpr int kEnsembleCheckpointFormatVersion = 2;  // two models (Detector::ensemble): a reader of 1 refuses it

// Sets LibTorch's intra-op threads (and OpenMP's) once for the process, so callers budget the 2 cores together,
// and keeps the allocator from returning tensor memory to the OS between passes.
void set_compute_threads(int threads);

// Multiply-adds x 2 of one forward pass with `voxels` non-empty voxels, counted layer by layer from the config
// (VFE linears, the three Conv3D, the RPN convolutions and deconvolutions, the 1x1 heads).
double network_gflops(const DetectorConfig& config, int voxels);

// GFLOP/s of a dense 3x3 Conv2d (64 -> 64 channels, 2 x 128 x 128) on this machine: the peak the network is
// measured against.
double measure_conv_gflops();

class Detector {
 public:
  explicit Detector(const DetectorConfig& config, uint64_t seed = 0);
  ~Detector();
  Detector(const Detector&) = delete;
  Detector& operator=(const Detector&) = delete;

  // Throws InvalidInput naming the file for a damaged file, a file that is no voxeld checkpoint, another format
  // version, or weights that do not fit the checkpoint's own config.
  // Every record of the archive is checked against its CRC-32 first (io/zip_archive.h), and every tensor its
  // pickle declares against the record that holds it (io/torch_pickle.h); an ensemble's first model named by
  // reference must be a single model's file (never an ensemble: no chain of references).
  static std::unique_ptr<Detector> load(const std::string& path, CheckpointMeta* meta = nullptr);
  // Written to PATH.tmp and renamed: a kill mid-write never leaves a damaged checkpoint. half_weights stores the
  // floating-point parameters as float16 (half the file, for the model zoo); load() reads either into float32.
  // first_by_reference (an ensemble only): the checkpoint file the first model was loaded from, in PATH's own
  // directory; PATH then holds its file name and a fingerprint of its records instead of its weights, and load()
  // reads it from beside PATH (InvalidInput where it is missing or no longer the same file). The zoo's pair so
  // shares cpu_real_roi.ckpt.
  void save(const std::string& path, const CheckpointMeta& meta, bool half_weights = false,
            const std::string& first_by_reference = {}) const;

  // Two models as one: each detects the cloud at half the score threshold and their boxes are fused as the
  // test-time flip fuses its two views (detector/box_fusion.h): a box both find keeps their score-weighted mean box
  // and mean score, a box only one finds keeps half its score. config() and anchors() are the first model's; the
  // two must detect the same classes over the same point range (InvalidInput otherwise). save() writes both into
  // one checkpoint (format version 2), which load() reads back as the ensemble.
  static std::unique_ptr<Detector> ensemble(std::unique_ptr<Detector> first, std::unique_ptr<Detector> second);
  int ensemble_size() const;  // 1 for a single model

  const DetectorConfig& config() const;
  const AnchorSet& anchors() const;
  int64_t parameter_count() const;

  // Where the network runs: "cpu" (the default), "cuda" or "cuda:N". Throws InvalidInput for another name and
  // Unsupported where this build's LibTorch has no CUDA or sees no such GPU. On a GPU detection runs the reference
  // modules (the inference plan's kernels are the CPU's); inputs are moved to the device, results read back.
  void set_device(const std::string& device);
  std::string device() const;
  static void check_device(const std::string& device);  // set_device's checks, without a model

  // Points already cropped as the config wants (see crop_points in detector/sample.h).
  std::vector<Detection> detect(const PointCloud& points, StageTimes* times = nullptr,
                                const DetectOptions& options = {});
  // Several clouds in one forward pass, each with its own post-processing; times are the whole batch's.
  std::vector<std::vector<Detection>> detect_batch(const std::vector<const PointCloud*>& clouds,
                                                   const std::vector<DetectOptions>& options,
                                                   StageTimes* times = nullptr);
  // The same weights over another extent of the grid (every stage is convolutional, so they detect on a wider x-y
  // range as they do on the trained one): surround detection's sectors (net/surround.h). Only the point range
  // differs from config(); it must divide into the voxel size and the network's strides (InvalidInput otherwise).
  std::unique_ptr<Detector> with_point_range(const std::array<double, 6>& point_range) const;
  // Non-empty voxels of the last detect() call.
  int last_voxel_count() const;
  // One optimiser step of plain SGD on a batch of the given samples' targets, both stages where the config has
  // two (for benchmarks); returns the loss.
  double benchmark_train_step(const std::vector<PointCloud>& points, const std::vector<std::vector<GroundTruth>>& gt);

  struct Impl;
  Impl& impl() { return *impl_; }

 private:
  // detect_batch of this model alone (its partners, where it has any, are not asked).
  std::vector<std::vector<Detection>> detect_alone(const std::vector<const PointCloud*>& clouds,
                                                   const std::vector<DetectOptions>& options, StageTimes* times);
  // detect_alone without the test-time flip: every cloud one view.
  std::vector<std::vector<Detection>> detect_views(const std::vector<const PointCloud*>& clouds,
                                                   const std::vector<DetectOptions>& options, StageTimes* times);
  static std::unique_ptr<Detector> load_verified(const std::string& path, const CheckpointArchive& archive,
                                                 CheckpointMeta* meta);
  std::unique_ptr<Impl> impl_;
};

}  // namespace voxeld
