// The offline subcommands of the voxeld binary. main.cpp parses argv into these typed structs (CLI11);
// each run_* function calls the model library and returns the process exit code.
#pragma once

#include <string>
#include <vector>

#include "cli/eval_command.h"
#include "http/server.h"

namespace voxeld::cli {

struct RenderArgs {
  // Either a KITTI tree and frame ids ...
  std::string data_root;
  std::string split = "training";
  std::vector<std::string> frames;  // "all" renders every frame of the split
  // ... or one loose cloud with optional calibration, image and labels.
  std::string cloud_file;
  std::string calib_file, image_file, labels_file;

  std::string out_dir;
  std::string color = "height";  // height | reflectance
  double metres_per_pixel = 0.1;
};

int run_render(const RenderArgs& args);

// EvalArgs, run_eval: cli/eval_command.h

struct SimulateArgs {
  std::string out_dir;  // write a KITTI training tree here
  int frames = 100;
  long long seed = 0;
  bool no_images = false;
  double val_fraction = 0.2;
  double road_turn_degrees = 0;
  std::string compare_to;   // a real KITTI root: print real vs synthetic figures
  std::string backgrounds;  // ROOT[:SPLIT] of real scans: hybrid frames (simulated objects in real scans)
  std::string bank;         // ROOT[:SPLIT] of labelled real frames: their objects pasted into hybrid frames
  int bank_objects = 4;     // with --bank
};

int run_simulate(const SimulateArgs& args);

struct TrainArgs {
  std::string config = "cpu_default_roi";  // a built-in name or a config file
  std::vector<std::string> data;           // KITTI roots, each ROOT or ROOT:SPLIT (default split train)
  std::vector<std::string> val;            // validation roots, ROOT or ROOT:SPLIT (default split val)
  std::string out_dir;
  int epochs = 0;      // 0: the config's
  int batch_size = 0;  // 0: the config's
  int max_frames = 0;  // cap on frames a root (0 = all)
  int val_every = 1;
  int early_stop = 0;             // patience in validations (0: off); needs val
  double early_stop_delta = 1.0;  // AP points
  bool resume = false;
  double checkpoint_minutes = 10;
  long long seed = 0;
  int threads = 2;
  std::vector<std::string> set;        // config overrides, key=value
  std::string progress_file;           // JSON progress for the server's job manager
  std::vector<std::string> bank;       // ROOT[:SPLIT] of labelled real frames (default split train)
  std::vector<std::string> negatives;  // ROOT[:SPLIT] of mine-negatives trees (default split train)
  std::string init;                    // checkpoint whose weights start the run
  std::string teacher;                 // checkpoint (one model or an ensemble) to distil, with distill_alpha
  // Data-parallel training (net/data_parallel.h): -1 / empty where not given (then torchrun's WORLD_SIZE, RANK,
  // MASTER_ADDR, MASTER_PORT, else one process).
  int world_size = -1;
  int rank = -1;
  std::string master;  // HOST:PORT of rank 0's rendezvous store
  double dist_timeout = 600;
  int local_ranks = 0;            // > 0: start this many ranks on this machine as child processes
  std::vector<std::string> argv;  // the command line, for the ranks --local-ranks starts
  std::string device = "cpu";     // cpu, cuda, cuda:N
  bool reference = false;         // train through the autograd modules, not the fused kernels
};
int run_train(const TrainArgs& args, const std::string& command_line);

struct DetectArgs {
  std::string model;       // checkpoint
  std::string cloud_file;  // one cloud ...
  std::string calib_file;
  bool json = false;
  std::string render_dir;
  std::string data_root;  // ... or frames of a KITTI tree
  std::string split = "training";
  std::string frames;             // ImageSets file or 'all'
  std::string out_dir;            // KITTI result files
  double score_threshold = -1;    // < 0: the model's
  double nms_iou = -1;            // < 0: the model's
  bool first_stage_only = false;  // a two-stage model scored on its dense head's boxes
  bool test_time_flip = false;    // the cloud and its mirror image, boxes fused (DetectOptions::test_time_flip)
  std::string fov = "front";      // front | full (net/surround.h)
  int threads = 2;
  std::string device = "cpu";  // cpu, cuda, cuda:N
  std::string progress_file;   // JSON progress for the server's job manager
};
int run_detect(const DetectArgs& args);

// `voxeld pseudo-label`: a model labels unlabelled scans for self-training (ST3D-style): boxes scoring at least
// `positive` become labels, those between `ignore` and `positive` ignored regions (DontCare with a 3D box: neither
// positive nor negative in training).
struct PseudoLabelArgs {
  std::string model;
  std::string data;  // KITTI ROOT[:SPLIT], or a raw drive directory with velodyne_points/data/*.bin and calib.txt
  std::string out_dir;
  double positive = 0.6, ignore = 0.3;
  // > 0 (a raw drive only): a confident box stays a label only where every scan this many either side holds a box
  // of its class within match_distance metres once the ego-motion (ICP) is taken out; else an ignored region.
  int temporal_window = 0;
  double match_distance = 2.0;
  int threads = 2;
};
int run_pseudo_label(const PseudoLabelArgs& args);

// `voxeld mine-negatives`: hard negatives for training. A model detects every frame of a labelled KITTI tree; each
// detection scoring at least `score` and farther than `clearance` metres from every labelled object (false_positives
// in detector/results.h) is kept. The output is a KITTI tree of those frames whose labels are the false positives,
// which `voxeld train --negatives` pastes, unlabelled, into training frames (aug_negative_objects).
struct MineNegativesArgs {
  std::string model;
  std::string data;  // KITTI ROOT[:SPLIT] with labels
  std::string out_dir;
  double score = 0.3, clearance = 2.0;
  int threads = 2;
};
int run_mine_negatives(const MineNegativesArgs& args);

// `voxeld export`: a checkpoint rewritten with float16 weights (half the size: the model zoo's files), its config,
// notes and progress kept. Two --model: both as one ensemble checkpoint (Detector::ensemble), the first's progress
// kept and both models' notes.
struct ExportArgs {
  std::vector<std::string> models;
  std::string out;
  bool first_by_reference = false;  // the ensemble names the first --model's file (beside --out) for its weights
};
int run_export(const ExportArgs& args);

int run_serve(const http::ServeOptions& options);

}  // namespace voxeld::cli
