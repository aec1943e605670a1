// voxeld: the command users run. It scores result files itself (`voxeld eval` without --plots, `voxeld
// eval-tracking`): that needs neither LibTorch nor PCL nor OpenCV, whose loading and static initialisers are 0.8 s of
// every process start, most of an evaluation of KITTI's 3769 val frames. Every other subcommand (and --help) is
// voxeld-core's, the binary beside this one, started in this process by exec: the same PID, arguments, environment and
// exit status.
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>

#include "cli/eval_command.h"
#include "cli/eval_tracking_command.h"
#include "cli/exit_status.h"

namespace {

bool asks_for_plots(int argc, char** argv) {
  for (int i = 2; i < argc; ++i)
    if (std::strcmp(argv[i], "--plots") == 0 || std::strncmp(argv[i], "--plots=", 8) == 0) return true;
  return false;
}

// A subcommand the front runs itself: parsed as voxeld-core parses it, run with its errors reported.
template <class Add, class Run>
int parse_and_run(int argc, char** argv, Add add, Run run) {
  CLI::App app{"voxeld: LiDAR 3D object detection (VoxelNet + Voxel RoI pooling) -- train, evaluate, serve"};
  app.require_subcommand(1);
  add(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  return voxeld::cli::run_reporting_errors(run);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc >= 2 && std::strcmp(argv[1], "eval") == 0 && !asks_for_plots(argc, argv)) {
    voxeld::cli::EvalArgs eval;
    return parse_and_run(
        argc, argv, [&](CLI::App& app) { voxeld::cli::add_eval_command(app, eval); },
        [&] { return voxeld::cli::run_eval(eval, nullptr); });
  }
  if (argc >= 2 && std::strcmp(argv[1], "eval-tracking") == 0) {
    voxeld::cli::EvalTrackingArgs eval_tracking;
    return parse_and_run(
        argc, argv, [&](CLI::App& app) { voxeld::cli::add_eval_tracking_command(app, eval_tracking); },
        [&] { return voxeld::cli::run_eval_tracking(eval_tracking); });
  }
  std::error_code ec;
  const std::filesystem::path self = std::filesystem::read_symlink("/proc/self/exe", ec);
  const std::string core = ((ec ? std::filesystem::path(argv[0]) : self).parent_path() / "voxeld-core").string();
  // OpenMP's idle threads spin for 300,000 rounds by default before they sleep: beside another busy process
  // (a training job beside the server, two tests at once) the spinning takes the cores the other needs, and each
  // runs several times slower (a short training run beside another: 14.5 s against 2.7 s at 3,000 rounds; a
  // process alone runs as fast at 3,000). It must be set before libgomp loads, so here; a user's own is kept.
  setenv("GOMP_SPINCOUNT", "3000", 0);
  execv(core.c_str(), argv);
  std::fprintf(stderr, "voxeld: error: cannot start %s (%s); it is installed beside voxeld\n", core.c_str(),
               std::strerror(errno));
  return 1;
}
