// Training of the detector: samples from one or more KITTI trees (SynthKITTI or real), augmentation and target
// assignment in a background thread, SGD with the seed's step schedule or AdamW with one-cycle, gradient clipping,
// atomic checkpoints each epoch and on a time interval, resume after a kill, validation with the KITTI AP, and the
// per-component losses to CSV and a PNG plot.
#pragma once

#include <atomic>
#include <functional>
#include <string>
#include <vector>

#include "detector/config.h"
#include "eval/kitti_eval.h"
#include "net/distributed.h"

namespace voxeld {

struct TrainData {
  std::string root;             // KITTI root
  std::string split = "train";  // ImageSets/<split>.txt; every frame when the file is absent
  int max_frames = 0;           // 0 = all
};

struct TrainProgress {
  int epoch = 0, epochs = 0;  // epoch is 1-based while running
  long step = 0, steps = 0;   // optimiser steps over the whole run
  double loss = 0, positive_cls = 0, negative_cls = 0, regression = 0, direction = 0, lr = 0;
  bool two_stage = false;  // the RoI head's losses below are meaningful
  double roi_confidence = 0, roi_regression = 0;
  double samples_per_second = 0, eta_seconds = 0;
};

struct EpochRecord {
  int epoch = 0;
  double train_loss = 0, val_loss = 0;
  double val_positive_cls = 0, val_negative_cls = 0, val_regression = 0, val_direction = 0;
  bool validated = false;
  double car_3d_ap40_moderate = 0, car_bev_ap40_moderate = 0, car_3d_ap11_moderate = 0;
  // Every class the config detects (Car too), moderate difficulty, in the config's order.
  struct ClassFigures {
    std::string name;
    double ap40_3d = 0, ap40_bev = 0, ap11_3d = 0;
  };
  std::vector<ClassFigures> moderate;
  double mean_frame_iou = 0;
  double seconds = 0;
  long samples = 0;  // training samples seen by the end of this epoch, all ranks (the learning curve's x)
};

// Early stopping on the validation: the run stops at the end of an epoch once the best Car moderate 3D AP40 has not
// risen by min_delta over the last `patience` validations. The config's epochs stay the cap (and set the schedule).
// A run whose validations are all 0 has learnt nothing yet and goes on; so does one before min_epochs, which the
// trainer sets to first_stoppable_epoch: at a high learning rate the validation swings by more than the delta and
// most of the gain comes as the rate falls.
struct EarlyStop {
  int patience = 0;        // validations; 0 = off
  double min_delta = 1.0;  // AP points
  int min_epochs = 0;      // no stop before the end of this epoch
};

// The first epoch at whose end early stopping may end a run of `config.epochs`: one-cycle's once its cosine
// annealing has brought the learning rate below a quarter of its peak (80% of the steps), SGD's once it has decayed.
// SynthKITTI rows of the seed's table at a cap of 10 epochs validated at 0.5, 0.5, 6.8, 0.5 3D AP40 over epochs
// 1-4 and reached 36-39 at 9-10; a stop allowed from the one-cycle peak (epoch 4) had ended one at 5.9.
int first_stoppable_epoch(const DetectorConfig& config);

// Whether the validated epochs among `epochs` (in order) have reached the plateau `rule` describes.
bool plateaued(const std::vector<EpochRecord>& epochs, const EarlyStop& rule);

struct TrainOptions {
  DetectorConfig config;
  std::vector<TrainData> train;
  std::vector<TrainData> val;        // empty: no validation
  std::vector<TrainData> bank;       // labelled real frames whose objects aug_bank_objects pastes
  std::vector<TrainData> negatives;  // trees of voxeld mine-negatives, whose labels aug_negative_objects pastes
  std::string init;                  // a checkpoint whose weights start the run (same network shape); empty: random
  // Distillation: a checkpoint (one model or an ensemble) whose scores blend into the targets, config.distill_alpha
  // its share (net/stages.h Teacher); the same voxel grid and anchors as the config. Empty: none.
  std::string teacher;
  std::string out_dir;
  int val_every = 1;     // validate every K epochs (and after the last)
  EarlyStop early_stop;  // needs val
  // A resumed run's epochs before this run (OUT/epochs.json): early stopping and the validation curve read them.
  std::vector<EpochRecord> earlier_epochs;
  bool resume = false;             // continue from out_dir/latest.ckpt
  double checkpoint_minutes = 10;  // also checkpoint on this interval within an epoch
  uint64_t seed = 0;
  int threads = 2;                                        // LibTorch intra-op threads; one more thread prepares batches
  std::string notes;                                      // written into every checkpoint (the command line, the data)
  std::function<void(const TrainProgress&)> on_progress;  // called every few steps
  std::function<void(const EpochRecord&)> on_epoch;       // called after each epoch's checkpoint and validation
  const std::atomic<bool>* cancel = nullptr;              // set to stop after the current step (checkpointed)
  // Data-parallel training (net/data_parallel.h): each rank runs train_detector with its rank; each trains on its
  // shard of every epoch's shuffle at config.batch_size frames a step (the global batch is world_size times it);
  // rank 0 alone checkpoints, validates, writes losses and reports progress.
  DistributedOptions distributed;
  std::string device = "cpu";  // "cpu", "cuda" or "cuda:N" (Detector::set_device)
  // Train through the autograd modules alone (the reference path), not the fused kernels (net/train_kernels.h).
  bool reference = false;
  // The network, its batches and the optimiser's state in float64 (CPU only): for checking the fused path against
  // the reference over many steps, where float32's rounding grows past any tight bar. Not for models to serve.
  bool float64 = false;
};

// Where the training steps' time went, in seconds summed over the steps: waiting for the producer's batch,
// batching, the first stage's forward, the losses (the RoI head's forward with them), backward, and the update
// (collectives, clipping, the optimiser).
struct StepPhases {
  double wait = 0, batch = 0, forward = 0, losses = 0, backward = 0, update = 0;
};

struct TrainResult {
  std::string checkpoint;  // out_dir/latest.ckpt
  std::vector<EpochRecord> epochs;
  bool cancelled = false;
  bool stopped_early = false;  // the validation plateaued (TrainOptions::early_stop) before the last epoch
  double seconds = 0;
  // The training steps of this run: their time, samples (all ranks'), and the part of it in collectives.
  long steps = 0;
  double step_seconds = 0, samples = 0;
  double collective_seconds = 0;
  int64_t allreduce_bytes_step = 0;  // gradient bytes all-reduced a step
  int allreduce_buckets_step = 0;
  int world_size = 1;
  StepPhases phases;                // rank 0's
  std::vector<double> step_losses;  // the (global) total loss of each step of this run
};

TrainResult train_detector(const TrainOptions& options);

// The detector's KITTI evaluation on frames of a tree (no augmentation): both IoU sets and the per-frame IoU.
class Detector;
struct Validation {
  eval::EvalResult result;   // the strict (official) IoU set
  eval::EvalResult lenient;  // BEV / 3D at 0.5 for cars
  eval::PerFrameIou iou;
  double seconds_per_frame = 0;
};
Validation validate_detector(Detector& detector, const std::vector<TrainData>& data);

}  // namespace voxeld
