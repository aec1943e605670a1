// The offline subcommands of the voxeld binary. main.cpp parses argv into these typed structs (CLI11);
// each run_* function calls the model library and returns the process exit code.
#pragma once

#include <string>
#include <vector>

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

struct EvalArgs {
  std::string gt_dir;   // KITTI label_2 directory
  std::string det_dir;  // KITTI result files (label format + score)
  std::string frames;   // an ImageSets file (one id a line); empty = every ground-truth frame
  std::vector<std::string> classes = {"Car", "Pedestrian", "Cyclist"};
  std::string json_out;   // write the JSON report here
  std::string plots_dir;  // write precision-recall and per-frame IoU PNGs here
};

int run_eval(const EvalArgs& args);

struct SimulateArgs {
  std::string out_dir;  // write a KITTI training tree here
  int frames = 100;
  long long seed = 0;
  bool no_images = false;
  double val_fraction = 0.2;
  std::string compare_to;  // a real KITTI root: print real vs synthetic figures
};

int run_simulate(const SimulateArgs& args);

}  // namespace voxeld::cli
