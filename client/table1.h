// voxeld-client reproduce-table1: the seed's ablation (its Table I, rows (a)-(e), and (f) with the RoI head) run
// through a server's job API as a user would schedule it: one train job a row on the same SynthKITTI data, seed and
// step budget, then eval jobs of each checkpoint on SynthKITTI val and on real KITTI frames, one job at a time,
// each followed over its event stream; the measured rows are written beside the seed's figures as Markdown with
// the loss curves and per-frame IoU plots of rows (e) and (f), and with --patience every row's learning curve
// (validation AP against samples seen) until its plateau.
#pragma once

#include <string>
#include <vector>

#include "api.h"

namespace voxeld::client {

struct Table1Options {
  std::string out = "model/zoo/reports/table1/table1.md";  // the report; its PNGs are written beside it
  std::string config = "cpu_default";                      // base config of every row (the grid sized for 2 cores)
  long frames = 750;                                       // SynthKITTI frames simulated (train split 80%, val 20%)
  long data_seed = 2027;                                   // SynthKITTI seed
  int epochs = 2;                    // of every row: the same step budget, or with patience its cap
  std::string middle = "sparse";     // rows (d)-(f): conv3d (dense, VoxelNet's) or sparse (the served models')
  std::vector<long> seeds = {1, 2};  // training seeds; the seed_rows run with each, the others the first
  std::string seed_rows = "ef";      // rows trained with every seed
  // Training to the plateau: each row validated on SynthKITTI val every epoch and stopped once its Car moderate 3D
  // AP40 has not gained min_delta over `patience` validations (train jobs' early_stop); 0: a fixed budget.
  int patience = 0;
  double min_delta = 1.0;
  std::vector<std::string> real;     // ROOT:SPLIT of real labelled KITTI trees scored as one set
  std::string rows = "abcdef";       // which rows to run
  bool allow_existing_jobs = false;  // the report is measured from a clean server state unless this is set
  bool resume = false;  // reuse the succeeded jobs of OUT.jobs.json, resume its interrupted ones (a run cut short)
  std::string notes;    // a Markdown file of the reader's notes, put under the verdicts
};

// Returns the exit code (0 when every job succeeded and the report was written).
int reproduce_table1(Api& api, const Table1Options& options);

}  // namespace voxeld::client
