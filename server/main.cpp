// voxeld-core: every subcommand, one per job, so offline and served paths run the same library code. Users run
// `voxeld` (server/front.cpp), which hands it every subcommand but the image-free `eval`.
#include <unistd.h>
#include <CLI/CLI.hpp>
#include <cstdio>
#include <exception>

#include <filesystem>

#include "cli/commands.h"
#include "cli/eval_tracking_command.h"
#include "cli/exit_status.h"
#include "cli/track_command.h"
#include "common/error.h"
#include "common/text.h"
#include "detector/config.h"
#include "eval/eval_plots.h"

int main(int argc, char** argv) {
  CLI::App app{"voxeld: LiDAR 3D object detection (VoxelNet + Voxel RoI pooling) -- train, evaluate, serve"};
  app.require_subcommand(1);

  voxeld::cli::RenderArgs render;
  CLI::App* render_cmd = app.add_subcommand("render", "Draw a frame: bird's-eye view and camera image with boxes");
  render_cmd->add_option("file", render.cloud_file, "A loose point cloud (.bin, .pcd, .ply)");
  render_cmd->add_option("--data", render.data_root, "KITTI root (with training/ and/or testing/)");
  render_cmd->add_option("--split", render.split, "training or testing")->capture_default_str();
  render_cmd->add_option("--frame", render.frames, "Frame id(s) under --data, or 'all'");
  render_cmd->add_option("--calib", render.calib_file, "KITTI calib file for a loose cloud");
  render_cmd->add_option("--image", render.image_file, "Camera image for a loose cloud (needs --calib)");
  render_cmd->add_option("--labels", render.labels_file, "KITTI label/result file for a loose cloud (needs --calib)");
  render_cmd->add_option("--out", render.out_dir, "Output directory")->required();
  render_cmd->add_option("--color", render.color, "Colour points by height or reflectance")->capture_default_str();
  render_cmd->add_option("--resolution", render.metres_per_pixel, "Bird's-eye view metres a pixel")
      ->capture_default_str();

  voxeld::cli::EvalArgs eval;
  CLI::App* eval_cmd = voxeld::cli::add_eval_command(app, eval);
  voxeld::cli::TrackArgs track;
  CLI::App* track_cmd = voxeld::cli::add_track_command(app, track);
  voxeld::cli::EvalTrackingArgs eval_tracking;
  CLI::App* eval_tracking_cmd = voxeld::cli::add_eval_tracking_command(app, eval_tracking);

  voxeld::cli::SimulateArgs simulate;
  CLI::App* simulate_cmd =
      app.add_subcommand("simulate", "Write a SynthKITTI dataset (KITTI format) from the LiDAR simulator");
  simulate_cmd->add_option("--out", simulate.out_dir, "Output KITTI root (training/, ImageSets/)");
  simulate_cmd->add_option("--frames", simulate.frames, "Number of frames")->capture_default_str();
  simulate_cmd->add_option("--seed", simulate.seed, "Random seed: the same seed gives identical files")
      ->capture_default_str();
  simulate_cmd->add_flag("--no-images", simulate.no_images, "Skip image_2 (camera pictures)");
  simulate_cmd->add_option("--val-fraction", simulate.val_fraction, "Share of frames in ImageSets/val.txt")
      ->capture_default_str();
  simulate_cmd->add_option(
      "--road-turn", simulate.road_turn_degrees,
      "Turn each scene's road U[-DEG, DEG] degrees against the sensor (default 0: roads ahead, as KITTI's drives)");
  simulate_cmd->add_option("--compare-to", simulate.compare_to, "Real KITTI root: print real vs synthetic figures");
  simulate_cmd->add_option("--backgrounds", simulate.backgrounds,
                           "Real KITTI root, ROOT or ROOT:SPLIT: ray cast simulated objects into its scans (hybrid)");
  simulate_cmd->add_option("--bank", simulate.bank,
                           "Real KITTI root, ROOT or ROOT:SPLIT: bank of real objects to paste");
  simulate_cmd->add_option("--bank-objects", simulate.bank_objects, "Real objects pasted a hybrid frame (with --bank)")
      ->capture_default_str();

  const std::string builtin_list = voxeld::text::join(voxeld::builtin_config_names());  // as load_config knows them
  voxeld::cli::TrainArgs train;
  CLI::App* train_cmd = app.add_subcommand("train", "Train the detector on KITTI trees (SynthKITTI or real)");
  train_cmd->add_option("--config", train.config, "a built-in config (" + builtin_list + ") or a config file")
      ->capture_default_str();
  train_cmd->add_option("--data", train.data, "Training KITTI root, ROOT or ROOT:SPLIT (repeatable)")->required();
  train_cmd->add_option("--val", train.val, "Validation KITTI root, ROOT or ROOT:SPLIT (repeatable)");
  train_cmd->add_option("--out", train.out_dir, "Output directory (checkpoints, losses.csv, losses.png)")->required();
  train_cmd->add_option("--epochs", train.epochs, "Override the config's epochs");
  train_cmd->add_option("--batch-size", train.batch_size, "Override the config's batch size");
  train_cmd->add_option("--max-frames", train.max_frames, "Use at most this many frames of each root");
  train_cmd->add_option("--val-every", train.val_every, "Validate every K epochs")->capture_default_str();
  train_cmd->add_option("--early-stop", train.early_stop,
                        "Stop once Car moderate 3D AP40 on --val has not gained --early-stop-delta over this many "
                        "validations (the epochs stay the cap)");
  train_cmd->add_option("--early-stop-delta", train.early_stop_delta, "AP points an --early-stop gain needs")
      ->capture_default_str();
  train_cmd->add_flag("--resume", train.resume, "Continue from OUT/latest.ckpt");
  train_cmd->add_option("--checkpoint-minutes", train.checkpoint_minutes, "Also checkpoint this often")
      ->capture_default_str();
  train_cmd->add_option("--seed", train.seed, "Random seed")->capture_default_str();
  train_cmd->add_option("--threads", train.threads, "Compute threads")->capture_default_str();
  train_cmd
      ->add_option("--device", train.device,
                   "cpu, cuda or cuda:N (with several ranks, cuda: rank R on GPU R mod the GPUs seen)")
      ->capture_default_str();
  train_cmd->add_flag("--reference", train.reference,
                      "Train through the autograd modules (the reference path), not the fused training kernels");
  train_cmd->add_option("--set", train.set, "Override a config key: key=value (repeatable)");
  train_cmd->add_option("--progress-file", train.progress_file, "Keep JSON progress in this file (server jobs)");
  train_cmd->add_option("--bank", train.bank,
                        "Real KITTI root, ROOT or ROOT:SPLIT: bank of real objects pasted by aug_bank_objects "
                        "(repeatable)");
  train_cmd->add_option("--negatives", train.negatives,
                        "KITTI root, ROOT or ROOT:SPLIT, of voxeld mine-negatives: hard negatives pasted, unlabelled, "
                        "by aug_negative_objects (repeatable)");
  train_cmd->add_option("--init", train.init,
                        "Start from this checkpoint's weights (fine-tuning; a new optimiser and schedule)");
  train_cmd->add_option("--teacher", train.teacher,
                        "Distil this checkpoint (one model or an ensemble): its scores blend into the targets, "
                        "--set distill_alpha=A its share");
  train_cmd->add_option("--world-size", train.world_size,
                        "Data-parallel ranks in all (or $WORLD_SIZE); each trains --batch-size frames a step");
  train_cmd->add_option("--rank", train.rank, "This process's rank in [0, world size) (or $RANK)");
  train_cmd->add_option("--master", train.master,
                        "HOST:PORT where rank 0 serves the rendezvous (or $MASTER_ADDR and $MASTER_PORT)");
  train_cmd
      ->add_option("--dist-timeout", train.dist_timeout,
                   "Seconds a rank waits for the others (rendezvous and each step) before it fails")
      ->capture_default_str();
  train_cmd
      ->add_option("--local-ranks", train.local_ranks,
                   "Start this many data-parallel ranks on this machine (child processes, --threads each)")
      ->check(CLI::Range(1, 64));

  voxeld::cli::PseudoLabelArgs pseudo;
  CLI::App* pseudo_cmd =
      app.add_subcommand("pseudo-label",
                         "Label unlabelled scans with a model for self-training: a KITTI tree of confident labels and "
                         "ignored regions");
  pseudo_cmd->add_option("--model", pseudo.model, "Checkpoint")->required();
  pseudo_cmd
      ->add_option("--data", pseudo.data,
                   "Scans: a KITTI root (ROOT or ROOT:SPLIT) or a raw drive directory (velodyne_points/data/, "
                   "calib.txt)")
      ->required();
  pseudo_cmd->add_option("--out", pseudo.out_dir, "Output KITTI root")->required();
  pseudo_cmd->add_option("--positive", pseudo.positive, "Score at or above which a box becomes a label")
      ->capture_default_str();
  pseudo_cmd
      ->add_option("--ignore", pseudo.ignore,
                   "Score at or above which a box (below --positive) becomes an ignored region")
      ->capture_default_str();
  pseudo_cmd
      ->add_option("--temporal-window", pseudo.temporal_window,
                   "Raw drive: keep a confident box as a label only where every scan this many either side agrees "
                   "after the ego-motion (ICP); a flickering one becomes an ignored region (0: off)")
      ->capture_default_str();
  pseudo_cmd
      ->add_option("--match-distance", pseudo.match_distance,
                   "Metres (bird's eye view) within which a neighbouring scan's box agrees, with --temporal-window")
      ->capture_default_str();
  pseudo_cmd->add_option("--threads", pseudo.threads, "Compute threads")->capture_default_str();

  voxeld::cli::MineNegativesArgs mine;
  CLI::App* mine_cmd =
      app.add_subcommand("mine-negatives",
                         "Hard negatives: a model's confident detections far from every label of a KITTI tree, as a "
                         "KITTI tree that train --negatives pastes into training frames as background");
  mine_cmd->add_option("--model", mine.model, "Checkpoint")->required();
  mine_cmd->add_option("--data", mine.data, "Labelled KITTI tree, ROOT or ROOT:SPLIT")->required();
  mine_cmd->add_option("--out", mine.out_dir, "Output KITTI root")->required();
  mine_cmd->add_option("--score", mine.score, "Score at or above which a detection may be a negative")
      ->capture_default_str();
  mine_cmd
      ->add_option("--clearance", mine.clearance,
                   "Metres (bird's eye view) a negative's centre keeps from every labelled object")
      ->capture_default_str();
  mine_cmd->add_option("--threads", mine.threads, "Compute threads")->capture_default_str();

  voxeld::cli::DetectArgs detect;
  CLI::App* detect_cmd = app.add_subcommand("detect", "Detect objects in one cloud or in frames of a KITTI tree");
  detect_cmd->add_option("--model", detect.model, "Checkpoint")->required();
  detect_cmd->add_option("file", detect.cloud_file, "One point cloud (.bin, .pcd, .ply)");
  detect_cmd->add_option("--calib", detect.calib_file, "KITTI calib: crop to the camera, add camera boxes");
  detect_cmd->add_flag("--json", detect.json, "Print detections as JSON");
  detect_cmd->add_option("--render", detect.render_dir, "Write bird's-eye-view pictures of the detections here");
  detect_cmd->add_option("--data", detect.data_root, "KITTI root");
  detect_cmd->add_option("--split", detect.split, "training or testing")->capture_default_str();
  detect_cmd->add_option("--frames", detect.frames, "ImageSets file of frame ids, or all");
  detect_cmd->add_option("--out", detect.out_dir, "Directory for KITTI result files");
  detect_cmd->add_option("--score-threshold", detect.score_threshold, "Drop detections scoring below this");
  detect_cmd->add_option("--nms-iou", detect.nms_iou, "Rotated BEV IoU of the final NMS (default: the model's)");
  detect_cmd->add_flag("--test-time-flip", detect.test_time_flip,
                       "Detect the cloud and its mirror image (y -> -y) in one batch and fuse the two views' boxes");
  detect_cmd->add_flag("--first-stage-only", detect.first_stage_only,
                       "Two-stage model: score the dense head's (RPN's) own boxes, skipping the RoI head");
  detect_cmd
      ->add_option("--fov", detect.fov,
                   "front (the model's range ahead; the camera's view with --calib) or full (all around the "
                   "sensor: four quarter-turn sectors)")
      ->capture_default_str();
  detect_cmd->add_option("--threads", detect.threads, "Compute threads")->capture_default_str();
  detect_cmd->add_option("--device", detect.device, "cpu, cuda or cuda:N")->capture_default_str();
  detect_cmd->add_option("--progress-file", detect.progress_file, "Keep JSON progress in this file (server jobs)");

  voxeld::cli::ExportArgs export_args;
  CLI::App* export_cmd =
      app.add_subcommand("export", "Rewrite a checkpoint with float16 weights (half the size; the model zoo's files)");
  export_cmd
      ->add_option("--model", export_args.models,
                   "Checkpoint to read; give two for one ensemble checkpoint of both (their boxes fused)")
      ->required();
  export_cmd->add_option("--out", export_args.out, "Checkpoint to write")->required();
  export_cmd->add_flag("--first-by-reference", export_args.first_by_reference,
                       "Two --model: store the first by its file name (it must lie in --out's directory) and a "
                       "fingerprint, not its weights; loading reads it from beside the ensemble");

  voxeld::http::ServeOptions serve;
  double max_body_mb = 64;
  int max_header_kb = 64;
  double memory_budget_mb = 0;
  CLI::App* serve_cmd = app.add_subcommand("serve", "Serve the detector over HTTP (REST, JSON)");
  serve_cmd->add_option("--host", serve.host, "Address to bind")->capture_default_str();
  serve_cmd->add_option("--port", serve.port, "Port (0: any free port)")->capture_default_str();
  serve_cmd->add_option(
      "--model", serve.models,
      "A model to serve, NAME=PATH or PATH (named by its file's stem); repeatable. None: every "
      "checkpoint of --model-dir, or model/zoo/cpu_real_roi_pair.ckpt (the CPU default: two two-stage "
      "models as one)");
  serve_cmd->add_option("--default-model", serve.default_model,
                        "The model detection uses where a request names none (default: the first --model)");
  serve_cmd->add_option("--model-dir", serve.model_dir,
                        "Directory of checkpoints: listed by /v1/models, loadable by file name, served at start "
                        "without --model");
  serve_cmd->add_option("--data-root", serve.data_roots,
                        "Directory that {\"path\": ...} requests may read (repeatable)");
  serve_cmd->add_option("--api-key", serve.api_key, "Bearer key for state-changing routes (or $VOXELD_API_KEY)")
      ->envname("VOXELD_API_KEY");
  std::string api_key_file;
  serve_cmd->add_option("--api-key-file", api_key_file,
                        "File whose first line is the key (keeps it out of the process's command line)");
  serve_cmd->add_flag("--auth-all", serve.auth_all, "Require the key on every route but /health and /ready");
  serve_cmd->add_option("--max-body-mb", max_body_mb, "Largest request body (413 above)")->capture_default_str();
  serve_cmd->add_option("--max-points", serve.max_points, "Largest cloud in points (413 above)")->capture_default_str();
  serve_cmd
      ->add_option("--http-threads", serve.http_threads,
                   "HTTP threads kept ready (more start while connections are held)")
      ->capture_default_str();
  serve_cmd->add_option("--max-connections", serve.max_connections, "Open connections at most (one more: 503)")
      ->capture_default_str()
      ->check(CLI::Range(1, 65536));
  serve_cmd
      ->add_option("--max-event-streams", serve.max_event_streams,
                   "Job event streams (/v1/jobs/{id}/events) open at once (one more: 503)")
      ->capture_default_str()
      ->check(CLI::Range(1, 4096));
  serve_cmd
      ->add_option("--max-streams", serve.max_streams,
                   "Tracking streams (/v1/streams/{name}) held at once (one more: 503)")
      ->capture_default_str()
      ->check(CLI::Range(1, 4096));
  serve_cmd
      ->add_option("--stream-idle-seconds", serve.stream_idle_seconds,
                   "A tracking stream without a frame for this long is dropped")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 86400.0));
  serve_cmd
      ->add_option("--memory-budget-mb", memory_budget_mb,
                   "Memory that request bodies, decoded images and model loads may hold at once (503 above); "
                   "0: half the machine's")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1e7));
  serve_cmd->add_option("--max-models", serve.max_models, "Models served at once (a load of one more: 409)")
      ->capture_default_str()
      ->check(CLI::Range(1, 256));
  serve_cmd->add_option("--max-header-kb", max_header_kb, "Request line and headers at most, KiB (431 above)")
      ->capture_default_str()
      ->check(CLI::Range(1, 1024));
  serve_cmd
      ->add_option("--header-timeout", serve.header_timeout_s,
                   "Seconds a connection has for its request line and headers (bodies: 256 KiB/s on average after it)")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 3600.0));
  serve_cmd->add_option("--device", serve.device, "Where the served model runs: cpu, cuda or cuda:N")
      ->capture_default_str();
  serve_cmd->add_option("--threads", serve.compute_threads, "LibTorch/OpenMP threads for detection")
      ->capture_default_str();
  serve_cmd->add_option("--queue", serve.queue_capacity, "Detection requests that may wait (503 above)")
      ->capture_default_str();
  serve_cmd->add_option("--max-batch", serve.max_batch, "Queued detection requests run in one forward pass")
      ->capture_default_str();
  serve_cmd->add_option("--state-dir", serve.state_dir, "Job records (SQLite) and job directories")
      ->default_str(voxeld::http::default_state_dir());
  serve_cmd->add_option("--max-jobs", serve.max_jobs, "Jobs running at once (more wait queued)")->capture_default_str();
  serve_cmd
      ->add_option("--max-queued-jobs", serve.max_queued_jobs,
                   "Jobs that may wait queued (one more: 429 with Retry-After)")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  serve_cmd->add_option("--job-threads", serve.job_threads, "Compute threads of each job (lower CPU priority)")
      ->capture_default_str();
  serve_cmd
      ->add_option("--jobs-db", serve.jobs_db,
                   "The job store: sqlite:PATH, or postgresql://USER@HOST/DB shared by every replica (with a shared "
                   "--state-dir); or $VOXELD_JOBS_DB, which keeps a password off the command line")
      ->envname("VOXELD_JOBS_DB")
      ->default_str("sqlite:STATE_DIR/jobs.sqlite");
  serve_cmd
      ->add_option("--replica-id", serve.replica_id, "This server's name in a shared job store (or $VOXELD_REPLICA_ID)")
      ->envname("VOXELD_REPLICA_ID")
      ->default_str("HOSTNAME:PID");
  serve_cmd
      ->add_option("--job-lease-seconds", serve.job_lease_s,
                   "A running job's lease in the store: a replica silent this long loses its jobs to the others")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 3600.0));

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }

  return voxeld::cli::run_reporting_errors([&]() -> int {
    if (render_cmd->parsed()) return voxeld::cli::run_render(render);
    if (eval_cmd->parsed()) return voxeld::cli::run_eval(eval, voxeld::eval::write_plots);
    if (eval_tracking_cmd->parsed()) return voxeld::cli::run_eval_tracking(eval_tracking);
    if (track_cmd->parsed()) return voxeld::cli::run_track(track);
    if (simulate_cmd->parsed()) return voxeld::cli::run_simulate(simulate);
    if (train_cmd->parsed()) {
      std::string command_line;
      for (int i = 0; i < argc; ++i) command_line += (i ? " " : "") + std::string(argv[i]);
      train.argv.assign(argv, argv + argc);
      return voxeld::cli::run_train(train, command_line);
    }
    if (detect_cmd->parsed()) return voxeld::cli::run_detect(detect);
    if (pseudo_cmd->parsed()) return voxeld::cli::run_pseudo_label(pseudo);
    if (mine_cmd->parsed()) return voxeld::cli::run_mine_negatives(mine);
    if (export_cmd->parsed()) return voxeld::cli::run_export(export_args);
    if (serve_cmd->parsed()) {
      serve.max_body_bytes = static_cast<size_t>(max_body_mb * 1024 * 1024);
      serve.max_header_bytes = static_cast<size_t>(max_header_kb) * 1024;
      serve.memory_budget_bytes = static_cast<size_t>(memory_budget_mb * 1024 * 1024);
      if (!api_key_file.empty()) {
        if (!serve.api_key.empty())
          throw voxeld::invalid_input("give the key once: --api-key (or $VOXELD_API_KEY) or --api-key-file");
        const std::string content = voxeld::text::read_file(api_key_file);
        const auto lines = voxeld::text::split_lines(content);
        if (!lines.empty()) serve.api_key = std::string(lines.front());
        while (!serve.api_key.empty() && (serve.api_key.back() == '\r' || serve.api_key.back() == ' '))
          serve.api_key.pop_back();
        if (serve.api_key.empty()) throw voxeld::invalid_input(api_key_file + ":1: field key: the key file is empty");
      }
      std::error_code ec;
      serve.binary = std::filesystem::read_symlink("/proc/self/exe", ec).string();
      if (ec) serve.binary = argv[0];
      // Job steps through the front beside this binary: it scores eval and eval-tracking steps itself, without
      // the second of loading LibTorch, PCL and OpenCV, and execs voxeld-core for the rest.
      const auto front = std::filesystem::path(serve.binary).parent_path() / "voxeld";
      if (std::filesystem::path(serve.binary).filename() == "voxeld-core" && access(front.c_str(), X_OK) == 0)
        serve.binary = front.string();
      return voxeld::cli::run_serve(serve);
    }
    return 1;
  });
}
