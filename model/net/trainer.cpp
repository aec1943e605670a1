// The training loop. One of the two translation units with LibTorch.
#include "net/trainer.h"

#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <mutex>
#include <numeric>
#include <thread>

#include <torch/csrc/autograd/profiler_legacy.h>
#include "common/error.h"
#include "common/text.h"
#include "detector/results.h"
#include "detector/sample.h"
#include "io/torch_pickle.h"
#include "net/data_parallel.h"
#include "net/stages.h"
#include "render/plots.h"
#include "render/render.h"

namespace fs = std::filesystem;

namespace voxeld {

namespace {

using Clock = std::chrono::steady_clock;

// The frame ids of a TrainData: its ImageSets split where the file exists, else every frame; capped.
std::vector<std::string> split_ids(const TrainData& d, const KittiIndex& index) {
  const fs::path split = fs::path(d.root) / "ImageSets" / (d.split + ".txt");
  std::vector<std::string> ids = fs::exists(split) ? index.image_set(d.split) : index.frame_ids();
  if (d.max_frames > 0 && static_cast<int>(ids.size()) > d.max_frames) ids.resize(static_cast<size_t>(d.max_frames));
  return ids;
}

struct LoadedFrames {
  std::vector<Sample> samples;
  std::vector<KittiFrame> frames;  // kept for validation (labels, calib, image size); points dropped
};

LoadedFrames load_frames(const std::vector<TrainData>& data, const DetectorConfig& config, bool keep_frames) {
  LoadedFrames out;
  for (const TrainData& d : data) {
    const KittiIndex index = KittiIndex::open(d.root);
    const std::vector<std::string> ids = split_ids(d, index);
    const size_t first = out.samples.size();
    out.samples.resize(first + ids.size());
    if (keep_frames) out.frames.resize(first + ids.size());
    std::exception_ptr failure;
#pragma omp parallel for schedule(dynamic, 8)
    for (long i = 0; i < static_cast<long>(ids.size()); ++i) {
      try {
        KittiFrame frame = index.load(ids[static_cast<size_t>(i)]);
        if (!frame.calib) throw not_found(d.root + ": frame " + frame.id + " has no calibration");
        out.samples[first + static_cast<size_t>(i)] = make_sample(frame, config);
        out.samples[first + static_cast<size_t>(i)].id = d.root + ":" + frame.id;
        if (keep_frames) {
          frame.points = PointCloud();
          out.frames[first + static_cast<size_t>(i)] = std::move(frame);
        }
      } catch (...) {
#pragma omp critical
        if (!failure) failure = std::current_exception();
      }
    }
    if (failure) std::rethrow_exception(failure);
  }
  return out;
}

// A batch ready for the network: voxels and targets of each sample (torch-free, built off the main thread).
struct PreparedBatch {
  std::vector<Voxels> voxels;
  std::vector<AnchorTargets> targets;
  std::vector<std::vector<GroundTruth>> gt;  // after augmentation: the second stage samples its RoIs against these
  std::vector<uint64_t> keys;  // each sample's place in the epoch's global order: the key of its random streams
  long step = 0;
  bool end = false;
};

// An epoch's frames for one rank, as torch's DistributedSampler deals them: one seeded shuffle on every rank,
// padded with its first frames to a multiple of the world size, every world_size-th from the rank's own offset.
// Entry j is the frame at global position j * world_size + rank; with one rank, the shuffle itself.
std::vector<size_t> epoch_shard(size_t frames, uint64_t seed, int epoch, int world_size, int rank) {
  std::vector<size_t> order(frames);
  std::iota(order.begin(), order.end(), 0);
  sim::Rng shuffle = sim::Rng::stream(seed, 1000003ULL + static_cast<uint64_t>(epoch));
  for (size_t i = order.size() - 1; i > 0; --i) std::swap(order[i], order[shuffle.next() % (i + 1)]);
  const size_t w = static_cast<size_t>(world_size);
  const size_t per_rank = (frames + w - 1) / w;
  std::vector<size_t> shard;
  for (size_t j = 0; j < per_rank; ++j) shard.push_back(order[(j * w + static_cast<size_t>(rank)) % frames]);
  return shard;
}

// Training mode, but BatchNorm on its running statistics where the config freezes it.
void set_training_mode(net::VoxelNetImpl& network, const DetectorConfig& c) {
  network.train();
  if (!c.freeze_batch_norm) return;
  for (const auto& m : network.modules(false)) {
    if (m->as<torch::nn::BatchNorm1d>() || m->as<torch::nn::BatchNorm2d>() || m->as<torch::nn::BatchNorm3d>())
      m->eval();
  }
}

class BatchQueue {
 public:
  explicit BatchQueue(size_t capacity) : capacity_(capacity) {}
  void push(PreparedBatch b) {
    std::unique_lock<std::mutex> lock(mutex_);
    not_full_.wait(lock, [&] { return queue_.size() < capacity_ || closed_; });
    if (closed_) return;
    queue_.push_back(std::move(b));
    not_empty_.notify_one();
  }
  PreparedBatch pop() {
    std::unique_lock<std::mutex> lock(mutex_);
    not_empty_.wait(lock, [&] { return !queue_.empty(); });
    PreparedBatch b = std::move(queue_.front());
    queue_.pop_front();
    not_full_.notify_one();
    return b;
  }
  void close() {
    std::lock_guard<std::mutex> lock(mutex_);
    closed_ = true;
    not_full_.notify_all();
  }

 private:
  size_t capacity_;
  std::deque<PreparedBatch> queue_;
  std::mutex mutex_;
  std::condition_variable not_full_, not_empty_;
  bool closed_ = false;
};

// One-cycle's peak: the fraction of the steps its learning rate rises over.
constexpr double kOneCyclePeak = 0.4;

double learning_rate(const DetectorConfig& c, long step, long total_steps, int epoch) {
  if (c.optimizer == OptimizerKind::Sgd) return epoch > c.lr_decay_epoch ? c.lr * 0.1 : c.lr;
  // One-cycle: cosine from lr/10 up to lr over the first 40% of the steps, then down to lr/1e4 (OpenPCDet's).
  const double pct = static_cast<double>(step) / std::max<long>(1, total_steps);
  const double lo = c.lr / 10, end = c.lr / 1e4;
  if (pct < kOneCyclePeak) return lo + (c.lr - lo) * (1 - std::cos(M_PI * pct / kOneCyclePeak)) / 2;
  return end + (c.lr - end) * (1 + std::cos(M_PI * (pct - kOneCyclePeak) / (1 - kOneCyclePeak))) / 2;
}

void set_lr(torch::optim::Optimizer& optimizer, double lr) {
  for (auto& group : optimizer.param_groups()) group.options().set_lr(lr);
}

// A step's loss components (in data-parallel training summed over the ranks: the global batch's).
struct StepLosses {
  double total = 0, pos = 0, neg = 0, reg = 0, dir = 0, roi_conf = 0, roi_reg = 0;
  explicit StepLosses(const net::Losses& l)
      : total(l.total.item<double>()),
        pos(l.positive_cls),
        neg(l.negative_cls),
        reg(l.regression),
        dir(l.direction),
        roi_conf(l.roi_confidence),
        roi_reg(l.roi_regression) {}
  std::vector<double> values() const { return {total, pos, neg, reg, dir, roi_conf, roi_reg}; }
  void set(const std::vector<double>& v) {
    total = v[0], pos = v[1], neg = v[2], reg = v[3], dir = v[4], roi_conf = v[5], roi_reg = v[6];
  }
};

struct LossSums {
  double total = 0, pos = 0, neg = 0, reg = 0, dir = 0, roi_conf = 0, roi_reg = 0;
  int count = 0;
  void add(const StepLosses& l) {
    total += l.total, pos += l.pos, neg += l.neg, reg += l.reg, dir += l.dir, roi_conf += l.roi_conf,
        roi_reg += l.roi_reg;
    ++count;
  }
  void add(const net::Losses& l) { add(StepLosses(l)); }
  double mean(double v) const { return count ? v / count : 0; }
};

// Like the seed's Fig. 5: each loss component on the training batches, and the validation total by epoch.
struct LossPoint {
  double epoch, total, positive, negative, regression, direction, roi_confidence, roi_regression;
};

void write_loss_plot(const std::string& path, const std::vector<EpochRecord>& epochs,
                     const std::vector<LossPoint>& train_points) {
  PlotSeries total{"train total", {}, {}}, pos{"train positive cls", {}, {}}, neg{"train negative cls", {}, {}},
      reg{"train regression", {}, {}}, dir{"train direction", {}, {}}, val{"val total", {}, {}},
      roi_conf{"train RoI confidence", {}, {}}, roi_reg{"train RoI regression", {}, {}};
  double hi = 1e-3, lo = 1e9;
  auto add = [&](PlotSeries& s, double x, double y) {
    if (!(y > 0)) return;
    s.x.push_back(x), s.y.push_back(y);
    hi = std::max(hi, y), lo = std::min(lo, y);
  };
  for (const LossPoint& p : train_points) {
    add(total, p.epoch, p.total), add(pos, p.epoch, p.positive), add(neg, p.epoch, p.negative);
    add(reg, p.epoch, p.regression), add(dir, p.epoch, p.direction);
    add(roi_conf, p.epoch, p.roi_confidence), add(roi_reg, p.epoch, p.roi_regression);
  }
  for (const EpochRecord& e : epochs)
    if (e.validated) add(val, e.epoch, e.val_loss);
  if (lo > hi) lo = hi / 10;  // nothing logged yet
  const double x_max = std::max(1.0, train_points.empty() ? 1.0 : train_points.back().epoch);
  PlotAxes axes{"losses (per component) and validation loss",
                "epoch",
                "loss",
                0,
                x_max,
                std::max(1e-3, lo * 0.8),
                hi * 1.2,
                true};
  std::vector<PlotSeries> series = {total, pos, neg, reg};
  for (const PlotSeries* optional : {&dir, &roi_conf, &roi_reg, &val})  // val: only where it was validated
    if (!optional->x.empty()) series.push_back(*optional);
  write_png(path, render_line_plot_png(axes, series));
}

// The learning curve: each validation's moderate 3D and BEV AP40 against the training samples seen, Car and every
// other class the model detects.
void write_validation_plot(const std::string& path, const std::vector<EpochRecord>& epochs) {
  std::vector<PlotSeries> series;
  auto curve = [&](const std::string& name) -> PlotSeries& {
    for (PlotSeries& s : series)
      if (s.label == name) return s;
    series.push_back({name, {}, {}});
    return series.back();
  };
  double x_max = 1;
  for (const EpochRecord& e : epochs) {
    if (!e.validated) continue;
    const double x = static_cast<double>(e.samples);
    x_max = std::max(x_max, x);
    for (const EpochRecord::ClassFigures& f : e.moderate) {
      PlotSeries& d3 = curve(f.name + " 3D AP40");
      d3.x.push_back(x), d3.y.push_back(f.ap40_3d);
      PlotSeries& bev = curve(f.name + " BEV AP40");
      bev.x.push_back(x), bev.y.push_back(f.ap40_bev);
    }
  }
  if (series.empty()) return;
  PlotAxes axes{"validation (moderate, strict IoU) against samples seen",
                "training samples",
                "AP40 (%)",
                0,
                x_max,
                0,
                100,
                false};
  write_png(path, render_line_plot_png(axes, series));
}

}  // namespace

int first_stoppable_epoch(const DetectorConfig& c) {
  if (c.optimizer == OptimizerKind::Sgd) return c.lr_decay_epoch < c.epochs ? c.lr_decay_epoch + 1 : 0;
  // learning_rate's anneal: (1 + cos(pi s)) / 2 = 1/4 at s = 2/3 of the steps after the peak.
  const double quarter = kOneCyclePeak + (1 - kOneCyclePeak) * 2.0 / 3.0;
  return static_cast<int>(std::ceil(quarter * c.epochs - 1e-9));
}

bool plateaued(const std::vector<EpochRecord>& epochs, const EarlyStop& rule) {
  if (rule.patience <= 0) return false;
  std::vector<double> ap;
  for (const EpochRecord& e : epochs)
    if (e.validated) ap.push_back(e.car_3d_ap40_moderate);
  if (epochs.empty() || epochs.back().epoch < rule.min_epochs) return false;
  const size_t recent = static_cast<size_t>(rule.patience);
  if (ap.size() <= recent) return false;
  const double best_before = *std::max_element(ap.begin(), ap.end() - static_cast<long>(recent));
  const double best_recent = *std::max_element(ap.end() - static_cast<long>(recent), ap.end());
  if (std::max(best_before, best_recent) <= 0) return false;  // nothing learnt yet
  return best_recent < best_before + rule.min_delta;
}

Validation validate_detector(Detector& detector, const std::vector<TrainData>& data) {
  const DetectorConfig& config = detector.config();
  std::vector<eval::EvalFrame> frames;
  double seconds = 0;
  for (const TrainData& d : data) {
    const KittiIndex index = KittiIndex::open(d.root);
    for (const std::string& id : split_ids(d, index)) {
      const KittiFrame frame = index.load(id);
      if (!frame.calib) throw not_found(d.root + ": frame " + id + " has no calibration");
      const PointCloud points = crop_points(frame.points, frame.calib, frame.image_size, config);
      const auto start = Clock::now();
      const std::vector<Detection> dets = detector.detect(points);
      seconds += std::chrono::duration<double>(Clock::now() - start).count();
      frames.push_back({d.root + ":" + id, frame.labels,
                        detections_to_kitti(dets, *frame.calib, frame.image_size.value_or(kKittiImageSize))});
    }
  }
  std::vector<std::string> names;
  for (const AnchorClass& c : config.classes) {
    if (c.name != "Van") names.push_back(c.name);
  }
  Validation v;
  auto results = eval::evaluate(frames, {eval::OverlapSet::strict(names), eval::OverlapSet::lenient(names)});
  v.result = std::move(results[0]);
  v.lenient = std::move(results[1]);
  v.iou = eval::per_frame_car_iou(frames);
  v.seconds_per_frame = frames.empty() ? 0 : seconds / static_cast<double>(frames.size());
  return v;
}

TrainResult train_detector(const TrainOptions& o) {
  const auto run_start = Clock::now();
  const DetectorConfig& c = o.config;
  c.validate();
  if (o.train.empty()) throw invalid_input("train: no training data");
  if (c.aug_bank_objects > 0 && o.bank.empty()) {
    throw invalid_input("train: aug_bank_objects = " + std::to_string(c.aug_bank_objects) +
                        " needs --bank ROOT[:SPLIT] (labelled real frames)");
  }
  if (c.aug_negative_objects > 0 && o.negatives.empty()) {
    throw invalid_input("train: aug_negative_objects = " + std::to_string(c.aug_negative_objects) +
                        " needs --negatives ROOT[:SPLIT] (a tree of voxeld mine-negatives)");
  }
  std::error_code ec;
  fs::create_directories(o.out_dir, ec);
  if (ec || !fs::is_directory(o.out_dir)) throw io_error(o.out_dir + ": cannot create output directory");
  set_compute_threads(o.threads);
  // First the rendezvous: a rank that never arrives is an error within the timeout, before any data loads.
  std::unique_ptr<net::DataParallel> parallel;
  if (o.distributed.enabled()) {
    std::fprintf(stderr, "rank %d of %d: rendezvous at %s:%d...\n", o.distributed.rank, o.distributed.world_size,
                 o.distributed.master_addr.c_str(), o.distributed.master_port);
    parallel = std::make_unique<net::DataParallel>(o.distributed);
  }
  const int world = parallel ? parallel->world_size() : 1;
  const int rank = parallel ? parallel->rank() : 0;
  const bool lead = rank == 0;  // checkpoints, losses, validation, progress

  const std::string latest = (fs::path(o.out_dir) / "latest.ckpt").string();
  const std::string latest_optim = (fs::path(o.out_dir) / "latest.optim").string();
  std::unique_ptr<Detector> detector;
  CheckpointMeta meta;
  const bool resuming = o.resume && fs::exists(latest);
  if (resuming) {
    detector = Detector::load(latest, &meta);
    if (format_config(detector->config()) != format_config(c)) {
      throw invalid_input(latest + ": was trained with another config ('" + detector->config().name +
                          "'); resume with the same --config or start a new --out");
    }
    if (meta.world_size != world) {
      throw invalid_input(latest + ": was trained on " + std::to_string(meta.world_size) +
                          " rank(s); resume it with --world-size " + std::to_string(meta.world_size) +
                          " (its data order and step count depend on it) or start a new --out");
    }
    if (lead)
      std::fprintf(stderr, "resuming from %s: %d epochs, %ld steps done\n", latest.c_str(), meta.epoch, meta.step);
  } else {
    detector = std::make_unique<Detector>(c, o.seed);
    if (!o.init.empty()) {
      // Fine-tuning: every parameter and buffer from the init checkpoint, by name and shape.
      const std::unique_ptr<Detector> init = Detector::load(o.init);
      if (init->ensemble_size() > 1)
        throw invalid_input(o.init + ": is an ensemble of " + std::to_string(init->ensemble_size()) +
                            " models; fine-tune from one of its members' checkpoints");
      torch::NoGradGuard no_grad;
      const auto from_params = init->impl().network->named_parameters(true);
      const auto from_buffers = init->impl().network->named_buffers(true);
      auto copy_all = [&](const torch::OrderedDict<std::string, torch::Tensor>& to,
                          const torch::OrderedDict<std::string, torch::Tensor>& from) {
        for (const auto& item : to) {
          const torch::Tensor* source = from.find(item.key());
          if (source == nullptr || !source->sizes().equals(item.value().sizes())) {
            throw invalid_input(o.init + ": its weights do not fit the config '" + c.name + "' (" + item.key() +
                                (source == nullptr ? " missing)" : " has another shape)"));
          }
          item.value().copy_(*source);
        }
      };
      copy_all(detector->impl().network->named_parameters(true), from_params);
      copy_all(detector->impl().network->named_buffers(true), from_buffers);
      std::fprintf(stderr, "initialised from %s\n", o.init.c_str());
    }
  }
  auto& impl = detector->impl();
  auto& network = impl.network;
  // Several ranks on "cuda": one GPU a rank, round robin over the GPUs this process sees.
  detector->set_device(o.device == "cuda" && world > 1 && torch::cuda::is_available()
                           ? "cuda:" + std::to_string(rank % static_cast<int>(torch::cuda::device_count()))
                           : o.device);
  const torch::Device device = impl.device;
  if (o.float64) {
    if (!device.is_cpu()) throw invalid_input("train: float64 is for the CPU");
    network->to(torch::kFloat64);
  }
  const torch::ScalarType type = o.float64 ? torch::kFloat64 : torch::kFloat32;
  if (parallel) {
    // Every rank resumes the same run (the same OUT, shared or copied) or none does; then rank 0's weights.
    const std::vector<double> agreed = parallel->sum({resuming ? 1.0 : 0.0, static_cast<double>(meta.step)});
    if (agreed[0] != (resuming ? world : 0) || agreed[1] != static_cast<double>(meta.step) * world) {
      throw invalid_input("rank " + std::to_string(rank) + ": " +
                          (resuming ? "resumes " + latest + " at step " + std::to_string(meta.step)
                                    : "found no " + latest + " to resume") +
                          ", and other ranks do otherwise: give every rank the same --out (a shared directory) and "
                          "the same --resume");
    }
    std::vector<torch::Tensor> state;
    for (const auto& p : network->parameters()) state.push_back(p.data());
    for (const auto& b : network->buffers()) state.push_back(b);
    parallel->broadcast(state);
  }

  if (lead) std::fprintf(stderr, "loading training frames...\n");
  LoadedFrames data = load_frames(o.train, c, false);
  if (data.samples.empty()) throw invalid_input("train: the training splits hold no frames");
  const GtDatabase database =
      c.aug_gt_sampling > 0 ? build_gt_database(data.samples, c.aug_gt_min_points) : GtDatabase{};
  // Real objects to paste (--bank) and hard negatives (--negatives: mine-negatives' false positives, its trees'
  // labels), each of the config's classes.
  const auto load_bank = [&](const std::vector<TrainData>& trees) {
    std::vector<std::string> types;
    for (const AnchorClass& k : c.classes) types.push_back(k.name);
    sim::ObjectBank all;
    for (const TrainData& d : trees) {
      sim::ObjectBank part = sim::build_object_bank(d.root, d.split, types, c.aug_gt_min_points);
      for (auto& object : part.objects) all.objects.push_back(std::move(object));
    }
    return all;
  };
  sim::ObjectBank bank, negatives;
  if (c.aug_bank_objects > 0) {
    bank = load_bank(o.bank);
    if (bank.objects.empty()) throw invalid_input("train: the --bank frames hold no object of the config's classes");
    std::fprintf(stderr, "object bank: %zu real objects\n", bank.objects.size());
  }
  if (c.aug_negative_objects > 0) {
    negatives = load_bank(o.negatives);
    if (negatives.objects.empty())
      throw invalid_input("train: the --negatives trees hold no negative of the config's classes");
    std::fprintf(stderr, "negative bank: %zu hard negatives\n", negatives.objects.size());
  }
  if (!bank.objects.empty() || !negatives.objects.empty()) {
    // The ground of every sample, where pasted objects stand (a scene without a plane gets none pasted).
    std::vector<Sample>& samples = data.samples;
#pragma omp parallel for schedule(dynamic, 16)
    for (long i = 0; i < static_cast<long>(samples.size()); ++i) {
      try {
        samples[static_cast<size_t>(i)].ground = sim::GroundEstimate::fit(samples[static_cast<size_t>(i)].points);
      } catch (const Error&) {
      }
    }
  }
  // A rank's frames an epoch, its steps (every rank the same number), the global batch.
  const size_t shard_size = (data.samples.size() + static_cast<size_t>(world) - 1) / static_cast<size_t>(world);
  const long steps_per_epoch =
      static_cast<long>((shard_size + static_cast<size_t>(c.batch_size) - 1) / static_cast<size_t>(c.batch_size));
  const long total_steps = steps_per_epoch * c.epochs;
  if (lead) {
    std::fprintf(stderr, "%zu training frames, %zu database objects, %ld steps an epoch, %d epochs, %lld parameters",
                 data.samples.size(), database.entries.size(), steps_per_epoch, c.epochs,
                 static_cast<long long>(detector->parameter_count()));
    if (parallel)
      std::fprintf(stderr, "; %d ranks x %d frames a step (%zu frames a rank an epoch)", world, c.batch_size,
                   shard_size);
    std::fprintf(stderr, "\n");
  }

  std::unique_ptr<torch::optim::Optimizer> optimizer;
  if (c.optimizer == OptimizerKind::Sgd) {
    optimizer = std::make_unique<torch::optim::SGD>(
        network->parameters(), torch::optim::SGDOptions(c.lr).momentum(c.momentum).weight_decay(c.weight_decay));
  } else {
    optimizer = std::make_unique<torch::optim::AdamW>(
        network->parameters(), torch::optim::AdamWOptions(c.lr).betas({0.95, 0.99}).weight_decay(c.weight_decay));
  }
  if (o.resume && fs::exists(latest_optim) && meta.step > 0) {
    verify_checkpoint_archive(latest_optim);  // checksums and declared sizes before LibTorch trusts them
    try {
      torch::serialize::InputArchive archive;
      archive.load_from(latest_optim);
      optimizer->load(archive);
      // The state was read onto the CPU: beside its parameters again.
      for (auto& item : optimizer->state()) {
        if (auto* sgd = dynamic_cast<torch::optim::SGDParamState*>(item.second.get())) {
          if (sgd->momentum_buffer().defined()) sgd->momentum_buffer(sgd->momentum_buffer().to(device));
        } else if (auto* adam = dynamic_cast<torch::optim::AdamWParamState*>(item.second.get())) {
          adam->exp_avg(adam->exp_avg().to(device));
          adam->exp_avg_sq(adam->exp_avg_sq().to(device));
          if (adam->max_exp_avg_sq().defined()) adam->max_exp_avg_sq(adam->max_exp_avg_sq().to(device));
        }
      }
    } catch (const std::exception& e) {
      throw invalid_input(latest_optim + ": damaged optimiser state (" + std::string(e.what()).substr(0, 160) + ")");
    }
  }
  auto save_all = [&](int epochs_done, long step) {
    if (!lead) return;
    CheckpointMeta m{epochs_done, step, o.notes, world};
    detector->save(latest, m);
    torch::serialize::OutputArchive archive;
    optimizer->save(archive);
    archive.save_to(latest_optim + ".tmp");
    fs::rename(latest_optim + ".tmp", latest_optim);
  };

  // Producer: augmentation, voxelization and targets for every batch from the resume point on.
  const long start_step = meta.step;
  BatchQueue queue(3);
  std::atomic<bool> stop_producer{false};
  std::exception_ptr producer_failure;
  std::thread producer([&] {
    try {
      for (int epoch = static_cast<int>(start_step / steps_per_epoch); epoch < c.epochs && !stop_producer; ++epoch) {
        const std::vector<size_t> shard = epoch_shard(data.samples.size(), o.seed, epoch, world, rank);
        for (long b = 0; b < steps_per_epoch && !stop_producer; ++b) {
          const long step = epoch * steps_per_epoch + b;
          if (step < start_step) continue;
          PreparedBatch batch;
          batch.step = step;
          for (long j = b * c.batch_size; j < std::min<long>((b + 1) * c.batch_size, static_cast<long>(shard.size()));
               ++j) {
            // Random streams keyed by the global position: the same sample gets the same augmentation whichever
            // rank and batch it lands in.
            const uint64_t k = static_cast<uint64_t>(j) * static_cast<uint64_t>(world) + static_cast<uint64_t>(rank);
            Sample s = data.samples[shard[static_cast<size_t>(j)]];
            sim::Rng rng = sim::Rng::stream(o.seed, static_cast<uint64_t>(step) * 131 + k);
            augment(s, c, database.entries.empty() ? nullptr : &database, rng, bank.objects.empty() ? nullptr : &bank,
                    negatives.objects.empty() ? nullptr : &negatives);
            batch.voxels.push_back(impl.voxelizer.voxelize(s.points, true, rng.next()));
            batch.targets.push_back(assign_targets(c, impl.anchors, s.gt));
            batch.gt.push_back(std::move(s.gt));
            batch.keys.push_back(k);
          }
          queue.push(std::move(batch));
        }
      }
    } catch (...) {
      producer_failure = std::current_exception();
    }
    PreparedBatch end;
    end.end = true;
    queue.push(std::move(end));
  });

  TrainResult result;
  result.checkpoint = latest;
  const std::string csv_path = (fs::path(o.out_dir) / "losses.csv").string();
  std::string csv = o.resume && fs::exists(csv_path)
                        ? text::read_file(csv_path)
                        : "epoch,step,split,total,positive_cls,negative_cls,regression,direction,lr,roi_confidence,"
                          "roi_regression\n";
  std::vector<LossPoint> train_points;
  LossSums epoch_sums, interval;
  auto last_checkpoint = Clock::now();
  const auto loop_start = Clock::now();
  long steps_done_here = 0;
  int current_epoch = static_cast<int>(start_step / steps_per_epoch) + 1;
  auto epoch_start = Clock::now();
  char line[512];
  // The RoI head's two columns of losses.csv: empty for a one-stage model.
  auto roi_columns = [&](double confidence, double regression) {
    if (!c.roi_head) return std::string(",");
    char cells[64];
    std::snprintf(cells, sizeof(cells), "%.6f,%.6f", confidence, regression);
    return std::string(cells);
  };

  const bool early_stopping = o.early_stop.patience > 0 && !o.val.empty();
  EarlyStop stop_rule = o.early_stop;
  stop_rule.min_epochs = std::max(stop_rule.min_epochs, first_stoppable_epoch(c));
  // Every epoch's record, a resumed run's earlier ones first: early stopping and the validation curve read them.
  std::vector<EpochRecord> history = o.earlier_epochs;
  // Whether the run stops here (early stopping); every rank learns rank 0's verdict in one collective.
  auto agreed_stop = [&](bool stop) {
    if (!early_stopping || !parallel) return stop;
    return parallel->sum({stop ? 1.0 : 0.0})[0] > 0;
  };
  // Ends an epoch: checkpoints, validation, records; returns whether early stopping ends the run here.
  auto finish_epoch = [&](int epoch, long step) {
    EpochRecord rec;
    rec.epoch = epoch;
    rec.train_loss = epoch_sums.mean(epoch_sums.total);
    rec.seconds = std::chrono::duration<double>(Clock::now() - epoch_start).count();
    rec.samples = step * c.batch_size * world;
    if (!lead) {  // the other ranks go on to the next step's collectives and wait there for rank 0
      epoch_sums = LossSums{};
      epoch_start = Clock::now();
      return agreed_stop(false);
    }
    save_all(epoch, step);
    detector->save((fs::path(o.out_dir) / ("epoch_" + std::to_string(epoch) + ".ckpt")).string(),
                   {epoch, step, o.notes, world});
    if (!o.val.empty() && (epoch % o.val_every == 0 || epoch == c.epochs)) {
      // Validation losses (no augmentation) and the KITTI AP.
      const LoadedFrames val = load_frames(o.val, c, false);
      LossSums sums;
      {
        torch::NoGradGuard no_grad;
        network->eval();
        for (size_t i = 0; i < val.samples.size(); ++i) {
          const Sample& s = val.samples[i];
          std::vector<sim::Rng> rngs = {sim::Rng::stream(o.seed, 7 + i)};  // the same RoI samples every epoch
          const Voxels v = impl.voxelizer.voxelize(s.points, false, 0);
          const auto out = network->forward(net::make_voxel_batch({v}, c).to(device));
          sums.add(net::detector_losses(*network, impl.anchors, out,
                                        net::make_target_batch({assign_targets(c, impl.anchors, s.gt)}).to(device),
                                        net::class_boxes({s.gt}), rngs));
        }
        set_training_mode(*network, c);
      }
      rec.validated = true;
      rec.val_loss = sums.mean(sums.total);
      rec.val_positive_cls = sums.mean(sums.pos), rec.val_negative_cls = sums.mean(sums.neg);
      rec.val_regression = sums.mean(sums.reg), rec.val_direction = sums.mean(sums.dir);
      std::snprintf(line, sizeof(line), "%d,%ld,val,%.6f,%.6f,%.6f,%.6f,%.6f,,%s\n", epoch, step, rec.val_loss,
                    rec.val_positive_cls, rec.val_negative_cls, rec.val_regression, rec.val_direction,
                    roi_columns(sums.mean(sums.roi_conf), sums.mean(sums.roi_reg)).c_str());
      csv += line;
      const Validation v = validate_detector(*detector, o.val);
      set_training_mode(*network, c);
      std::string others;
      for (const auto& cls : v.result.classes) {
        EpochRecord::ClassFigures f;
        f.name = cls.thresholds.name;
        f.ap40_3d = cls.curves[static_cast<size_t>(eval::Metric::ThreeD)][1].ap40;
        f.ap11_3d = cls.curves[static_cast<size_t>(eval::Metric::ThreeD)][1].ap11;
        f.ap40_bev = cls.curves[static_cast<size_t>(eval::Metric::Bev)][1].ap40;
        rec.moderate.push_back(f);
        if (f.name == "Car") {
          rec.car_3d_ap40_moderate = f.ap40_3d, rec.car_3d_ap11_moderate = f.ap11_3d;
          rec.car_bev_ap40_moderate = f.ap40_bev;
        } else {
          char figure[96];
          std::snprintf(figure, sizeof(figure), "; %s moderate AP40 3d %.2f bev %.2f", f.name.c_str(), f.ap40_3d,
                        f.ap40_bev);
          others += figure;
        }
      }
      rec.mean_frame_iou = v.iou.mean_over_frames;
      std::fprintf(stderr,
                   "\nepoch %d validation: loss %.4f; Car moderate AP40 3d %.2f bev %.2f, AP11 3d %.2f%s; mean frame "
                   "IoU %.3f; %.0f ms a frame\n",
                   epoch, rec.val_loss, rec.car_3d_ap40_moderate, rec.car_bev_ap40_moderate, rec.car_3d_ap11_moderate,
                   others.c_str(), rec.mean_frame_iou, v.seconds_per_frame * 1000);
    }
    result.epochs.push_back(rec);
    text::write_file_atomic(csv_path, csv);
    if (o.on_epoch) o.on_epoch(rec);
    write_loss_plot((fs::path(o.out_dir) / "losses.png").string(), result.epochs, train_points);
    history.push_back(rec);
    if (rec.validated) write_validation_plot((fs::path(o.out_dir) / "validation.png").string(), history);
    epoch_sums = LossSums{};
    epoch_start = Clock::now();
    return agreed_stop(early_stopping && rec.validated && plateaued(history, stop_rule));
  };

  // Whatever leaves this loop, the producer is stopped and joined first.
  struct JoinProducer {
    std::atomic<bool>& stop;
    BatchQueue& queue;
    std::thread& thread;
    ~JoinProducer() {
      stop = true;
      queue.close();
      if (thread.joinable()) thread.join();
    }
  } join_producer{stop_producer, queue, producer};

  set_training_mode(*network, c);
  network->set_fused_training(!o.reference);
  const std::vector<torch::Tensor> parameters = network->parameters();
  net::CountSum count_sum;
  if (parallel) count_sum = [&](const std::vector<double>& v) { return parallel->sum(v); };
  double step_seconds = 0;
  StepPhases phases;
  // VOXELD_TRAIN_TRACE=FILE: LibTorch's profiler on steps 3-6 of this run, as a Chrome trace (every op, forward and
  // backward, with its time).
  const char* trace_path = std::getenv("VOXELD_TRAIN_TRACE");
  std::unique_ptr<torch::autograd::profiler::RecordProfile> trace;
  if (parallel) parallel->reset_stats();  // the step loop's collectives only
  // A resumed run that had already plateaued (stopped early, then resumed) has nothing left to train.
  result.stopped_early = early_stopping && plateaued(history, stop_rule);
  while (!result.stopped_early) {
    if (trace_path != nullptr && lead && steps_done_here == 2)
      trace = std::make_unique<torch::autograd::profiler::RecordProfile>(std::string(trace_path));
    if (steps_done_here == 6) trace.reset();
    // A step's time: waiting for its batch, forward, backward, collectives, update; not the epoch's checkpoint
    // and validation.
    auto step_start = Clock::now();
    PreparedBatch batch = queue.pop();
    if (batch.end) break;
    auto phase_start = Clock::now();
    const auto phase = [&](double& seconds) {
      const auto now = Clock::now();
      seconds += std::chrono::duration<double>(now - phase_start).count();
      phase_start = now;
    };
    phases.wait += std::chrono::duration<double>(phase_start - step_start).count();
    const int epoch = static_cast<int>(batch.step / steps_per_epoch) + 1;
    if (epoch != current_epoch) {
      const auto epoch_end = Clock::now();
      if (finish_epoch(current_epoch, batch.step)) {
        result.stopped_early = true;
        break;
      }
      current_epoch = epoch;
      step_start += Clock::now() - epoch_end;
      phase_start = Clock::now();  // the epoch's checkpoint and validation are no step's phase
    }
    const double lr = learning_rate(c, batch.step, total_steps, epoch);
    set_lr(*optimizer, lr);
    const net::VoxelBatch voxels = net::make_voxel_batch(batch.voxels, c).to(device, type);
    const net::TargetBatch targets = net::make_target_batch(batch.targets).to(device, type);
    optimizer->zero_grad();
    phase(phases.batch);
    const net::FirstStageOutput out = network->forward(voxels);
    phase(phases.forward);
    std::vector<sim::Rng> roi_rngs;
    for (uint64_t key : batch.keys)
      roi_rngs.push_back(sim::Rng::stream(o.seed, 2000003ULL + static_cast<uint64_t>(batch.step) * 131 + key));
    const net::Losses losses =
        net::detector_losses(*network, impl.anchors, out, targets, net::class_boxes(batch.gt), roi_rngs, count_sum);
    phase(phases.losses);
    losses.total.backward();
    phase(phases.backward);
    StepLosses step_losses(losses);
    bool stop_requested = o.cancel != nullptr && o.cancel->load();
    if (parallel) {
      // Gradients summed (the losses were each rank's share of the global batch's), and with them the global loss
      // and whether any rank was asked to stop: every rank stops at the same step.
      std::vector<double> v = step_losses.values();
      v.push_back(stop_requested ? 1.0 : 0.0);
      v = parallel->sum_gradients(parameters, v);
      step_losses.set(v);
      stop_requested = v.back() > 0;
    }
    torch::nn::utils::clip_grad_norm_(parameters, c.grad_clip);
    optimizer->step();
    phase(phases.update);
    step_seconds += std::chrono::duration<double>(Clock::now() - step_start).count();
    epoch_sums.add(step_losses);
    interval.add(step_losses);
    result.step_losses.push_back(step_losses.total);
    ++steps_done_here;
    const long step = batch.step + 1;

    if (lead && (step % 10 == 0 || step == total_steps || steps_done_here == 1)) {
      const double elapsed = std::chrono::duration<double>(Clock::now() - loop_start).count();
      TrainProgress p;
      p.epoch = epoch, p.epochs = c.epochs, p.step = step, p.steps = total_steps;
      p.loss = interval.mean(interval.total), p.positive_cls = interval.mean(interval.pos);
      p.negative_cls = interval.mean(interval.neg), p.regression = interval.mean(interval.reg);
      p.direction = interval.mean(interval.dir), p.lr = lr;
      p.two_stage = c.roi_head;
      p.roi_confidence = interval.mean(interval.roi_conf), p.roi_regression = interval.mean(interval.roi_reg);
      p.samples_per_second = static_cast<double>(steps_done_here * c.batch_size * world) / std::max(elapsed, 1e-9);
      p.eta_seconds = (total_steps - step) * elapsed / std::max<long>(1, steps_done_here);
      std::snprintf(line, sizeof(line), "%d,%ld,train,%.6f,%.6f,%.6f,%.6f,%.6f,%.6g,%s\n", epoch, step, p.loss,
                    p.positive_cls, p.negative_cls, p.regression, p.direction, lr,
                    roi_columns(p.roi_confidence, p.roi_regression).c_str());
      csv += line;
      train_points.push_back({static_cast<double>(step) / steps_per_epoch, p.loss, p.positive_cls, p.negative_cls,
                              p.regression, p.direction, p.roi_confidence, p.roi_regression});
      char roi[96] = "";
      if (c.roi_head) std::snprintf(roi, sizeof(roi), " roi conf %.4f reg %.4f", p.roi_confidence, p.roi_regression);
      std::fprintf(stderr,
                   "\repoch %d/%d step %ld/%ld loss %.4f (pos %.4f neg %.4f reg %.4f dir %.4f%s) lr %.2e %.1f "
                   "samples/s ETA %ldm%02lds   ",
                   epoch, c.epochs, step, total_steps, p.loss, p.positive_cls, p.negative_cls, p.regression,
                   p.direction, roi, lr, p.samples_per_second, static_cast<long>(p.eta_seconds) / 60,
                   static_cast<long>(p.eta_seconds) % 60);
      std::fflush(stderr);
      if (o.on_progress) o.on_progress(p);
      interval = LossSums{};
    }
    if (lead && std::chrono::duration<double>(Clock::now() - last_checkpoint).count() > o.checkpoint_minutes * 60) {
      save_all(epoch - 1, step);
      text::write_file_atomic(csv_path, csv);
      last_checkpoint = Clock::now();
    }
    if (stop_requested) {
      save_all(epoch - 1, step);
      if (lead) text::write_file_atomic(csv_path, csv);
      result.cancelled = true;
      break;
    }
    if (step == total_steps) {
      finish_epoch(epoch, step);
      break;
    }
  }
  stop_producer = true;
  queue.close();
  if (producer.joinable()) producer.join();
  if (producer_failure) std::rethrow_exception(producer_failure);
  if (lead) std::fprintf(stderr, "\n");
  result.seconds = std::chrono::duration<double>(Clock::now() - run_start).count();
  result.steps = steps_done_here;
  result.step_seconds = step_seconds;
  result.phases = phases;
  result.samples = static_cast<double>(steps_done_here) * c.batch_size * world;
  result.world_size = world;
  if (parallel) {
    result.collective_seconds = parallel->stats().seconds;
    result.allreduce_bytes_step = parallel->stats().gradient_bytes_step;
    result.allreduce_buckets_step = parallel->stats().buckets_step;
  }
  return result;
}

}  // namespace voxeld
