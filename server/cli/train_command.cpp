#include <cstdio>
#include <filesystem>

#include "cli/commands.h"
#include "cli/job_progress.h"
#include "cli/local_ranks.h"
#include "common/error.h"
#include "common/text.h"
#include "kitti/dataset.h"
#include "net/detector.h"
#include "net/trainer.h"

namespace voxeld::cli {

namespace {

TrainData parse_root(const std::string& spec, const std::string& default_split, int max_frames) {
  TrainData d;
  const RootSpec r = parse_root_spec(spec, default_split);
  d.root = r.root, d.split = r.split;
  d.max_frames = max_frames;
  return d;
}

nlohmann::json epoch_json(const EpochRecord& e) {
  nlohmann::json j = {{"epoch", e.epoch}, {"train_loss", e.train_loss}, {"seconds", e.seconds}};
  if (e.validated) {
    j["val_loss"] = e.val_loss;
    j["car_moderate"] = {{"3d_ap40", e.car_3d_ap40_moderate},
                         {"bev_ap40", e.car_bev_ap40_moderate},
                         {"3d_ap11", e.car_3d_ap11_moderate}};
    j["moderate"] = nlohmann::json::object();  // every class the model detects
    for (const EpochRecord::ClassFigures& f : e.moderate)
      j["moderate"][f.name] = {{"3d_ap40", f.ap40_3d}, {"bev_ap40", f.ap40_bev}, {"3d_ap11", f.ap11_3d}};
    j["mean_frame_iou"] = e.mean_frame_iou;
  }
  j["samples"] = e.samples;
  return j;
}

// The record epoch_json wrote (a resumed run's earlier epochs); missing fields stay 0.
EpochRecord epoch_record(const nlohmann::json& j) {
  EpochRecord e;
  e.epoch = j.value("epoch", 0);
  e.train_loss = j.value("train_loss", 0.0);
  e.seconds = j.value("seconds", 0.0);
  e.samples = j.value("samples", 0L);
  if (j.contains("car_moderate") && j["car_moderate"].is_object()) {
    e.validated = true;
    e.val_loss = j.value("val_loss", 0.0);
    e.car_3d_ap40_moderate = j["car_moderate"].value("3d_ap40", 0.0);
    e.car_bev_ap40_moderate = j["car_moderate"].value("bev_ap40", 0.0);
    e.car_3d_ap11_moderate = j["car_moderate"].value("3d_ap11", 0.0);
    e.mean_frame_iou = j.value("mean_frame_iou", 0.0);
    if (j.contains("moderate") && j["moderate"].is_object()) {
      for (const auto& [name, f] : j["moderate"].items())
        e.moderate.push_back({name, f.value("3d_ap40", 0.0), f.value("bev_ap40", 0.0), f.value("3d_ap11", 0.0)});
    }
  }
  return e;
}

DetectorConfig train_config(const TrainArgs& args) {
  DetectorConfig config = load_config(args.config);
  config = with_overrides(config, args.set, "--config " + args.config + " with --set");
  if (args.epochs > 0) config.epochs = args.epochs;
  if (args.batch_size > 0) config.batch_size = args.batch_size;
  config.validate();
  return config;
}

}  // namespace

int run_train(const TrainArgs& args, const std::string& command_line) {
  install_stop_handler();  // first: a SIGTERM while the data loads stops at the first step, checkpointed
  if (args.data.empty()) throw invalid_input("train needs --data ROOT[:SPLIT]");
  if (args.out_dir.empty()) throw invalid_input("train needs --out DIR");
  if (!(args.dist_timeout > 0)) throw invalid_input("--dist-timeout: must be positive seconds");
  if (args.early_stop < 0) throw invalid_input("--early-stop: must be a number of validations >= 0");
  if (args.early_stop > 0 && args.val.empty())
    throw invalid_input("--early-stop needs --val ROOT[:SPLIT]: it stops on the validation's AP");
  if (!(args.early_stop_delta >= 0)) throw invalid_input("--early-stop-delta: must be AP points >= 0");
  Detector::check_device(args.device);
  if (args.local_ranks > 0) {
    if (args.world_size >= 0 || args.rank >= 0 || !args.master.empty())
      throw invalid_input("--local-ranks starts its own ranks: give it without --world-size, --rank and --master");
    train_config(args);  // checked here, once, so that a bad config is one error and not one a rank
    return run_local_ranks(args.argv, args.local_ranks, args.dist_timeout);
  }
  const DistributedOptions distributed =
      resolve_distributed(args.world_size, args.rank, args.master, args.dist_timeout);
  TrainOptions o;
  o.config = train_config(args);
  for (const auto& d : args.data) o.train.push_back(parse_root(d, "train", args.max_frames));
  for (const auto& d : args.val) o.val.push_back(parse_root(d, "val", 0));
  for (const auto& d : args.bank) o.bank.push_back(parse_root(d, "train", 0));
  for (const auto& d : args.negatives) o.negatives.push_back(parse_root(d, "train", 0));
  o.init = args.init;
  o.teacher = args.teacher;
  o.out_dir = args.out_dir;
  o.val_every = args.val_every;
  o.early_stop = {args.early_stop, args.early_stop_delta};
  o.resume = args.resume;
  o.checkpoint_minutes = args.checkpoint_minutes;
  o.seed = static_cast<uint64_t>(args.seed);
  o.threads = args.threads;
  o.notes = "command: " + command_line;
  o.distributed = distributed;
  o.device = args.device;
  o.reference = args.reference;

  // Epoch records survive a resume in OUT/epochs.json; the progress file carries them with the live step.
  namespace fs = std::filesystem;
  const std::string epochs_path = (fs::path(args.out_dir) / "epochs.json").string();
  nlohmann::json epochs = nlohmann::json::array();
  if (args.resume && fs::exists(epochs_path)) {
    try {
      epochs = nlohmann::json::parse(text::read_file(epochs_path));
    } catch (const nlohmann::json::exception&) {
      std::fprintf(stderr, "warning: %s is not valid JSON; starting a new epoch list\n", epochs_path.c_str());
    }
  }
  for (const nlohmann::json& e : epochs) o.earlier_epochs.push_back(epoch_record(e));
  nlohmann::json progress = {{"step_name", "train"}, {"epochs_done", epochs}};
  o.on_progress = [&](const TrainProgress& p) {
    progress.update({{"epoch", p.epoch},
                     {"epochs", p.epochs},
                     {"step", p.step},
                     {"steps", p.steps},
                     {"fraction", p.steps > 0 ? static_cast<double>(p.step) / p.steps : 0.0},
                     {"loss",
                      {{"total", p.loss},
                       {"positive_cls", p.positive_cls},
                       {"negative_cls", p.negative_cls},
                       {"regression", p.regression},
                       {"direction", p.direction}}},
                     {"lr", p.lr},
                     {"samples_per_second", p.samples_per_second},
                     {"eta_seconds", p.eta_seconds}});
    if (p.two_stage) {
      progress["loss"]["roi_confidence"] = p.roi_confidence;
      progress["loss"]["roi_regression"] = p.roi_regression;
    }
    write_progress(args.progress_file, progress);
  };
  o.on_epoch = [&](const EpochRecord& e) {
    epochs.push_back(epoch_json(e));
    text::write_file_atomic(epochs_path, epochs.dump(2) + "\n");
    progress["epochs_done"] = epochs;
    write_progress(args.progress_file, progress);
  };
  o.cancel = &stop_requested();
  const TrainResult r = train_detector(o);
  // The step loop's throughput (all ranks' samples), and in data-parallel training what the collectives cost.
  const double samples_per_second = r.step_seconds > 0 ? r.samples / r.step_seconds : 0;
  if (distributed.rank != 0) {
    std::printf("rank %d: %ld steps, %.1f%% of the step time in collectives\n", distributed.rank, r.steps,
                r.step_seconds > 0 ? 100 * r.collective_seconds / r.step_seconds : 0.0);
    return r.cancelled ? kExitCancelled : 0;
  }
  std::printf("%ld steps, %.3f samples/s", r.steps, samples_per_second);
  if (r.world_size > 1) {
    std::printf(
        " on %d ranks; %lld gradient bytes all-reduced a step (%d buckets); collectives %.1f%% of rank 0's "
        "step time",
        r.world_size, static_cast<long long>(r.allreduce_bytes_step), r.allreduce_buckets_step,
        r.step_seconds > 0 ? 100 * r.collective_seconds / r.step_seconds : 0.0);
  }
  std::printf("\n");
  if (r.steps > 0) {
    const StepPhases& f = r.phases;
    const double per = 1000.0 / static_cast<double>(r.steps);
    std::printf(
        "step time (ms a step): batch wait %.1f, batching %.1f, forward %.1f, losses and RoI head %.1f, backward %.1f, "
        "update %.1f\n",
        f.wait * per, f.batch * per, f.forward * per, f.losses * per, f.backward * per, f.update * per);
  }
  std::printf("%s after %zu epochs in %.1f s: %s\n", r.cancelled ? "cancelled" : "trained", r.epochs.size(), r.seconds,
              r.checkpoint.c_str());
  if (r.stopped_early) {
    std::vector<EpochRecord> all = o.earlier_epochs;
    all.insert(all.end(), r.epochs.begin(), r.epochs.end());
    const EpochRecord* best = nullptr;
    for (const EpochRecord& e : all)
      if (e.validated && (best == nullptr || e.car_3d_ap40_moderate > best->car_3d_ap40_moderate)) best = &e;
    std::printf(
        "stopped early at epoch %d of %d: Car moderate 3D AP40 best %.2f at epoch %d, no gain of %.2f over "
        "the last %d validations\n",
        all.empty() ? 0 : all.back().epoch, o.config.epochs, best ? best->car_3d_ap40_moderate : 0.0,
        best ? best->epoch : 0, o.early_stop.min_delta, o.early_stop.patience);
  }
  for (const EpochRecord& e : r.epochs) {
    std::printf("epoch %d: train loss %.4f", e.epoch, e.train_loss);
    if (e.validated) {
      std::printf(", val loss %.4f, Car moderate AP40 3d %.2f / bev %.2f, AP11 3d %.2f, mean frame IoU %.3f",
                  e.val_loss, e.car_3d_ap40_moderate, e.car_bev_ap40_moderate, e.car_3d_ap11_moderate,
                  e.mean_frame_iou);
    }
    std::printf(" (%.0f s)\n", e.seconds);
  }
  return r.cancelled ? kExitCancelled : 0;
}

}  // namespace voxeld::cli
