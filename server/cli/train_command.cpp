#include <cstdio>

#include "cli/commands.h"
#include "common/error.h"
#include "net/trainer.h"

namespace voxeld::cli {

namespace {

TrainData parse_root(const std::string& spec, const std::string& default_split, int max_frames) {
  TrainData d;
  const size_t colon = spec.rfind(':');
  if (colon != std::string::npos && colon > 0 && spec.find('/', colon) == std::string::npos) {
    d.root = spec.substr(0, colon);
    d.split = spec.substr(colon + 1);
  } else {
    d.root = spec;
    d.split = default_split;
  }
  d.max_frames = max_frames;
  return d;
}

}  // namespace

int run_train(const TrainArgs& args, const std::string& command_line) {
  if (args.data.empty()) throw invalid_input("train needs --data ROOT[:SPLIT]");
  if (args.out_dir.empty()) throw invalid_input("train needs --out DIR");
  DetectorConfig config = load_config(args.config);
  if (!args.set.empty()) {
    // Overrides: the config's own text with the given keys replaced, parsed again so they are validated.
    std::string text = format_config(config);
    for (const std::string& kv : args.set) {
      const size_t eq = kv.find('=');
      if (eq == std::string::npos) throw invalid_input("--set needs key=value, got '" + kv + "'");
      const std::string key = kv.substr(0, eq);
      const size_t at = text.find("\n" + key + " = ");
      if (at == std::string::npos && text.rfind(key + " = ", 0) != 0)
        throw invalid_input("--set: unknown key '" + key + "'");
      const size_t start = at == std::string::npos ? 0 : at + 1;
      const size_t end = text.find('\n', start);
      text.replace(start, end - start, key + " = " + kv.substr(eq + 1));
    }
    config = parse_config(text, "--config " + args.config + " with --set");
  }
  if (args.epochs > 0) config.epochs = args.epochs;
  if (args.batch_size > 0) config.batch_size = args.batch_size;
  config.validate();

  TrainOptions o;
  o.config = config;
  for (const auto& d : args.data) o.train.push_back(parse_root(d, "train", args.max_frames));
  for (const auto& d : args.val) o.val.push_back(parse_root(d, "val", 0));
  o.out_dir = args.out_dir;
  o.val_every = args.val_every;
  o.resume = args.resume;
  o.checkpoint_minutes = args.checkpoint_minutes;
  o.seed = static_cast<uint64_t>(args.seed);
  o.threads = args.threads;
  o.notes = "command: " + command_line;
  const TrainResult r = train_detector(o);
  std::printf("%s after %zu epochs in %.1f s: %s\n", r.cancelled ? "cancelled" : "trained", r.epochs.size(), r.seconds,
              r.checkpoint.c_str());
  for (const EpochRecord& e : r.epochs) {
    std::printf("epoch %d: train loss %.4f", e.epoch, e.train_loss);
    if (e.validated) {
      std::printf(", val loss %.4f, Car moderate AP40 3d %.2f / bev %.2f, AP11 3d %.2f, mean frame IoU %.3f",
                  e.val_loss, e.car_3d_ap40_moderate, e.car_bev_ap40_moderate, e.car_3d_ap11_moderate,
                  e.mean_frame_iou);
    }
    std::printf(" (%.0f s)\n", e.seconds);
  }
  return 0;
}

}  // namespace voxeld::cli
