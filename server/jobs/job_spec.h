// What a job request means: POST /v1/jobs bodies parsed and checked into a normalised JSON request (stored in
// SQLite, so a resumed job runs exactly what was accepted), and the voxeld commands that run it as child processes.
//
// train: {"kind": "train", "config": NAME_OR_PATH, "set": {KEY: VALUE}, "data": [DATA...], "val": [DATA...],
//         "epochs", "batch_size", "seed", "max_frames", "val_every", "checkpoint_minutes", "resume_from": {"job": ID}}
// eval:  {"kind": "eval", "model": {"name" | "path" | "job" | "served"} (default: the default served model), "data":
//         DATA or [DATA...] (several KITTI trees with distinct frame ids, scored as one set), "classes": [...]},
//         or with "detections": [{"root": DIR}...] (KITTI result files, one directory a dataset) instead of a model:
//         those scored, nothing detected
// eval-tracking: {"kind": "eval-tracking", "model": (as eval), "data": {"root": DIR (SPLIT/velodyne/SSSS/), "split",
//         "sequences": [SSSS...], "labels": DIR (default ROOT/SPLIT/label_02)}, "classes": [Car, Pedestrian],
//         "protocol": devkit | trackeval | both, "tracker": {association, max_misses, min_hits, birth_score,
//         min_score}, "ego_motion": none | icp}: voxeld track, then voxeld eval-tracking
// DATA:  {"root": DIR (inside a data root), "split": IMAGESET, "max_frames": N} or {"synthkitti": {"frames", "seed"}}
#pragma once

#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "http/data_roots.h"

namespace voxeld::jobs {

struct SpecContext {
  const http::DataRoots* data_roots = nullptr;
  std::string model_dir;      // {"model": {"name"}} resolves here
  std::string current_model;  // the default served model's checkpoint (eval default)
  // A served model's checkpoint, for {"model": {"served": NAME}}; throws ApiError (404) when none is served so.
  std::function<std::string(const std::string& name)> served_checkpoint;
  // A finished train job's checkpoint, for resume_from and {"model": {"job"}}; throws ApiError when there is none.
  std::function<std::string(long job_id)> job_checkpoint;
};

// Throws ApiError (400 malformed, 403 outside the data roots, 404 unknown model or job, 422 invalid values).
nlohmann::json normalise_job_request(const nlohmann::json& body, const SpecContext& context);

struct JobCommand {
  std::string name;               // simulate | train | detect | eval | track | eval-tracking
  std::vector<std::string> args;  // after the voxeld binary
};

// The steps of a normalised request, run in order in job_dir; resume continues a train job from its checkpoint.
// SynthKITTI sets are simulated into datasets_dir (shared by the jobs of one state directory). device: the
// server's --device, which the train and detect steps run on.
std::vector<JobCommand> job_commands(const nlohmann::json& request, const std::string& job_dir,
                                     const std::string& datasets_dir, bool resume, int threads,
                                     const std::string& device = "cpu");

// The bytes a normalised request will write: each SynthKITTI set not yet simulated into datasets_dir (2 MiB a
// frame: cloud, labels, calibration and image as the simulator writes them) and its run directory (256 MiB:
// checkpoints, results, plots). Checked against the state disk's free space at submit.
uint64_t job_disk_estimate(const nlohmann::json& request, const std::string& datasets_dir);

// Where a train job leaves its checkpoint.
std::string train_checkpoint(const std::string& job_dir);

}  // namespace voxeld::jobs
