// The training loop, as the stages of one run (Trainer below): set-up (ranks, the model, the data, the optimiser),
// the producer of prepared batches, one step (forward, losses, backward, all-reduce, update), progress, the end of
// an epoch (checkpoints, validation, records, early stopping). One of the translation units with LibTorch; what
// needs none of it is in net/train_data.h (frames, banks, shards, the batch queue) and net/train_plots.h.
#include "net/trainer.h"

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <thread>

#include <torch/csrc/autograd/profiler_legacy.h>
#include "common/error.h"
#include "common/text.h"
#include "detector/results.h"
#include "io/torch_pickle.h"
#include "net/data_parallel.h"
#include "net/stages.h"
#include "net/train_data.h"
#include "net/train_plots.h"

namespace fs = std::filesystem;

namespace voxeld {

namespace {

using Clock = std::chrono::steady_clock;
using train::LossPoint;
using train::PreparedBatch;

double seconds_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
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

// One training run. run() is the loop; each stage is a member named for what it does, in the order it runs.
class Trainer {
 public:
  explicit Trainer(const TrainOptions& o) : o_(o), c_(o.config) {}
  TrainResult run();

 private:
  // Set-up.
  void set_up();
  void check_options() const;
  void connect_ranks();
  void build_model();
  void init_from(const std::string& checkpoint);
  void place_model();
  void load_teacher();
  void load_data();
  void plan_steps();
  void make_optimizer();
  void resume_optimizer();
  // The producer thread: every batch from the resume point on, prepared off the step's thread.
  void produce();
  PreparedBatch prepare_batch(int epoch, long b, const std::vector<size_t>& shard) const;
  void stop_producer();
  // The loop.
  void loop();
  void train_step(const PreparedBatch& batch, int epoch, Clock::time_point step_start);
  void report_progress(int epoch, long step, double lr);
  void checkpoint(int epochs_done, long step);
  bool finish_epoch(int epoch, long step);
  void validate_epoch(EpochRecord& rec, int epoch, long step);
  void validation_losses(EpochRecord& rec, int epoch, long step);
  void validation_ap(EpochRecord& rec, int epoch);
  bool agreed_stop(bool stop);
  std::string roi_columns(double confidence, double regression) const;
  void finish_result();

  const TrainOptions& o_;
  const DetectorConfig& c_;
  const Clock::time_point run_start_ = Clock::now();
  std::unique_ptr<net::DataParallel> parallel_;
  int world_ = 1, rank_ = 0;
  bool lead_ = true;  // rank 0: checkpoints, losses, validation, progress
  std::string latest_, latest_optim_, csv_path_;
  std::unique_ptr<Detector> detector_;
  std::unique_ptr<Detector> teacher_detector_;  // with --teacher
  std::unique_ptr<net::Teacher> teacher_;
  CheckpointMeta meta_;
  bool resuming_ = false;
  torch::Device device_ = torch::kCPU;
  torch::ScalarType type_ = torch::kFloat32;
  // Data.
  train::LoadedFrames data_;
  GtDatabase database_;
  sim::ObjectBank bank_, negatives_;
  size_t shard_size_ = 0;
  long steps_per_epoch_ = 0, total_steps_ = 0, start_step_ = 0;
  std::unique_ptr<torch::optim::Optimizer> optimizer_;
  std::vector<torch::Tensor> parameters_;
  net::CountSum count_sum_;
  // The producer.
  train::BatchQueue queue_{3};
  std::atomic<bool> stop_producer_{false};
  std::exception_ptr producer_failure_;
  std::thread producer_;
  // Records.
  TrainResult result_;
  std::string csv_;
  std::vector<LossPoint> train_points_;
  LossSums epoch_sums_, interval_;
  std::vector<EpochRecord> history_;  // a resumed run's earlier epochs first: early stopping and the curve read them
  bool early_stopping_ = false;
  EarlyStop stop_rule_;
  Clock::time_point loop_start_, epoch_start_, last_checkpoint_;
  long steps_done_ = 0;
  double step_seconds_ = 0;
  StepPhases phases_;
  bool stop_requested_ = false;
};

void Trainer::check_options() const {
  c_.validate();
  if (o_.train.empty()) throw invalid_input("train: no training data");
  if (c_.aug_bank_objects > 0 && o_.bank.empty()) {
    throw invalid_input("train: aug_bank_objects = " + std::to_string(c_.aug_bank_objects) +
                        " needs --bank ROOT[:SPLIT] (labelled real frames)");
  }
  if (c_.aug_negative_objects > 0 && o_.negatives.empty()) {
    throw invalid_input("train: aug_negative_objects = " + std::to_string(c_.aug_negative_objects) +
                        " needs --negatives ROOT[:SPLIT] (a tree of voxeld mine-negatives)");
  }
  std::error_code ec;
  fs::create_directories(o_.out_dir, ec);
  if (ec || !fs::is_directory(o_.out_dir)) throw io_error(o_.out_dir + ": cannot create output directory");
}

// First the rendezvous: a rank that never arrives is an error within the timeout, before any data loads.
void Trainer::connect_ranks() {
  if (o_.distributed.enabled()) {
    std::fprintf(stderr, "rank %d of %d: rendezvous at %s:%d...\n", o_.distributed.rank, o_.distributed.world_size,
                 o_.distributed.master_addr.c_str(), o_.distributed.master_port);
    parallel_ = std::make_unique<net::DataParallel>(o_.distributed);
  }
  world_ = parallel_ ? parallel_->world_size() : 1;
  rank_ = parallel_ ? parallel_->rank() : 0;
  lead_ = rank_ == 0;
}

// A resumed run's model (same config and world size), or a new one, fine-tuned from --init where given.
void Trainer::build_model() {
  latest_ = (fs::path(o_.out_dir) / "latest.ckpt").string();
  latest_optim_ = (fs::path(o_.out_dir) / "latest.optim").string();
  csv_path_ = (fs::path(o_.out_dir) / "losses.csv").string();
  resuming_ = o_.resume && fs::exists(latest_);
  if (!resuming_) {
    detector_ = std::make_unique<Detector>(c_, o_.seed);
    if (!o_.init.empty()) init_from(o_.init);
    return;
  }
  detector_ = Detector::load(latest_, &meta_);
  if (format_config(detector_->config()) != format_config(c_)) {
    throw invalid_input(latest_ + ": was trained with another config ('" + detector_->config().name +
                        "'); resume with the same --config or start a new --out");
  }
  if (meta_.world_size != world_) {
    throw invalid_input(latest_ + ": was trained on " + std::to_string(meta_.world_size) +
                        " rank(s); resume it with --world-size " + std::to_string(meta_.world_size) +
                        " (its data order and step count depend on it) or start a new --out");
  }
  if (lead_)
    std::fprintf(stderr, "resuming from %s: %d epochs, %ld steps done\n", latest_.c_str(), meta_.epoch, meta_.step);
}

// Fine-tuning: every parameter and buffer from the init checkpoint, by name and shape.
void Trainer::init_from(const std::string& checkpoint) {
  const std::unique_ptr<Detector> init = Detector::load(checkpoint);
  if (init->ensemble_size() > 1)
    throw invalid_input(checkpoint + ": is an ensemble of " + std::to_string(init->ensemble_size()) +
                        " models; fine-tune from one of its members' checkpoints");
  torch::NoGradGuard no_grad;
  const auto from_params = init->impl().network->named_parameters(true);
  const auto from_buffers = init->impl().network->named_buffers(true);
  auto copy_all = [&](const torch::OrderedDict<std::string, torch::Tensor>& to,
                      const torch::OrderedDict<std::string, torch::Tensor>& from) {
    for (const auto& item : to) {
      const torch::Tensor* source = from.find(item.key());
      if (source == nullptr || !source->sizes().equals(item.value().sizes())) {
        throw invalid_input(checkpoint + ": its weights do not fit the config '" + c_.name + "' (" + item.key() +
                            (source == nullptr ? " missing)" : " has another shape)"));
      }
      item.value().copy_(*source);
    }
  };
  copy_all(detector_->impl().network->named_parameters(true), from_params);
  copy_all(detector_->impl().network->named_buffers(true), from_buffers);
  std::fprintf(stderr, "initialised from %s\n", checkpoint.c_str());
}

// The device (several ranks on "cuda": one GPU a rank, round robin), float64 where asked, and with several ranks
// the same run on each (every rank resumes the same step or none does) starting from rank 0's weights.
void Trainer::place_model() {
  auto& network = detector_->impl().network;
  detector_->set_device(o_.device == "cuda" && world_ > 1 && torch::cuda::is_available()
                            ? "cuda:" + std::to_string(rank_ % static_cast<int>(torch::cuda::device_count()))
                            : o_.device);
  device_ = detector_->impl().device;
  if (o_.float64) {
    if (!device_.is_cpu()) throw invalid_input("train: float64 is for the CPU");
    network->to(torch::kFloat64);
  }
  type_ = o_.float64 ? torch::kFloat64 : torch::kFloat32;
  if (!parallel_) return;
  const std::vector<double> agreed = parallel_->sum({resuming_ ? 1.0 : 0.0, static_cast<double>(meta_.step)});
  if (agreed[0] != (resuming_ ? world_ : 0) || agreed[1] != static_cast<double>(meta_.step) * world_) {
    throw invalid_input("rank " + std::to_string(rank_) + ": " +
                        (resuming_ ? "resumes " + latest_ + " at step " + std::to_string(meta_.step)
                                   : "found no " + latest_ + " to resume") +
                        ", and other ranks do otherwise: give every rank the same --out (a shared directory) and "
                        "the same --resume");
  }
  std::vector<torch::Tensor> state;
  for (const auto& p : network->parameters()) state.push_back(p.data());
  for (const auto& b : network->buffers()) state.push_back(b);
  parallel_->broadcast(state);
}

// The training frames, their ground-truth database, and the banks of real objects (--bank) and hard negatives
// (--negatives) of the config's classes, with the ground of every sample where either is pasted.
void Trainer::load_data() {
  if (lead_) std::fprintf(stderr, "loading training frames...\n");
  data_ = train::load_frames(o_.train, c_, false);
  if (data_.samples.empty()) throw invalid_input("train: the training splits hold no frames");
  if (c_.aug_gt_sampling > 0) database_ = build_gt_database(data_.samples, c_.aug_gt_min_points);
  if (c_.aug_bank_objects > 0) {
    bank_ = train::load_object_bank(o_.bank, c_);
    if (bank_.objects.empty()) throw invalid_input("train: the --bank frames hold no object of the config's classes");
    std::fprintf(stderr, "object bank: %zu real objects\n", bank_.objects.size());
  }
  if (c_.aug_negative_objects > 0) {
    negatives_ = train::load_object_bank(o_.negatives, c_);
    if (negatives_.objects.empty())
      throw invalid_input("train: the --negatives trees hold no negative of the config's classes");
    std::fprintf(stderr, "negative bank: %zu hard negatives\n", negatives_.objects.size());
  }
  if (!bank_.objects.empty() || !negatives_.objects.empty()) train::fit_grounds(data_.samples);
}

// A rank's frames an epoch, its steps (every rank the same number), the global batch.
void Trainer::plan_steps() {
  shard_size_ = (data_.samples.size() + static_cast<size_t>(world_) - 1) / static_cast<size_t>(world_);
  steps_per_epoch_ =
      static_cast<long>((shard_size_ + static_cast<size_t>(c_.batch_size) - 1) / static_cast<size_t>(c_.batch_size));
  total_steps_ = steps_per_epoch_ * c_.epochs;
  start_step_ = meta_.step;
  if (!lead_) return;
  std::fprintf(stderr, "%zu training frames, %zu database objects, %ld steps an epoch, %d epochs, %lld parameters",
               data_.samples.size(), database_.entries.size(), steps_per_epoch_, c_.epochs,
               static_cast<long long>(detector_->parameter_count()));
  if (parallel_)
    std::fprintf(stderr, "; %d ranks x %d frames a step (%zu frames a rank an epoch)", world_, c_.batch_size,
                 shard_size_);
  std::fprintf(stderr, "\n");
}

void Trainer::make_optimizer() {
  auto& network = detector_->impl().network;
  if (c_.optimizer == OptimizerKind::Sgd) {
    optimizer_ = std::make_unique<torch::optim::SGD>(
        network->parameters(), torch::optim::SGDOptions(c_.lr).momentum(c_.momentum).weight_decay(c_.weight_decay));
  } else {
    optimizer_ = std::make_unique<torch::optim::AdamW>(
        network->parameters(), torch::optim::AdamWOptions(c_.lr).betas({0.95, 0.99}).weight_decay(c_.weight_decay));
  }
  if (o_.resume && fs::exists(latest_optim_) && meta_.step > 0) resume_optimizer();
}

// The optimiser's state of a resumed run, read onto the CPU and moved beside its parameters again.
void Trainer::resume_optimizer() {
  verify_checkpoint_archive(latest_optim_);  // checksums and declared sizes before LibTorch trusts them
  try {
    torch::serialize::InputArchive archive;
    archive.load_from(latest_optim_);
    optimizer_->load(archive);
    for (auto& item : optimizer_->state()) {
      if (auto* sgd = dynamic_cast<torch::optim::SGDParamState*>(item.second.get())) {
        if (sgd->momentum_buffer().defined()) sgd->momentum_buffer(sgd->momentum_buffer().to(device_));
      } else if (auto* adam = dynamic_cast<torch::optim::AdamWParamState*>(item.second.get())) {
        adam->exp_avg(adam->exp_avg().to(device_));
        adam->exp_avg_sq(adam->exp_avg_sq().to(device_));
        if (adam->max_exp_avg_sq().defined()) adam->max_exp_avg_sq(adam->max_exp_avg_sq().to(device_));
      }
    }
  } catch (const std::exception& e) {
    throw invalid_input(latest_optim_ + ": damaged optimiser state (" + std::string(e.what()).substr(0, 160) + ")");
  }
}

void Trainer::checkpoint(int epochs_done, long step) {
  if (!lead_) return;
  detector_->save(latest_, CheckpointMeta{epochs_done, step, o_.notes, world_});
  torch::serialize::OutputArchive archive;
  optimizer_->save(archive);
  archive.save_to(latest_optim_ + ".tmp");
  fs::rename(latest_optim_ + ".tmp", latest_optim_);
}

// Augmentation, voxelization and targets of one batch of the rank's shard. Random streams are keyed by the global
// position: the same sample gets the same augmentation whichever rank and batch it lands in.
PreparedBatch Trainer::prepare_batch(int epoch, long b, const std::vector<size_t>& shard) const {
  const auto& impl = detector_->impl();
  PreparedBatch batch;
  batch.step = epoch * steps_per_epoch_ + b;
  const long end = std::min<long>((b + 1) * c_.batch_size, static_cast<long>(shard.size()));
  for (long j = b * c_.batch_size; j < end; ++j) {
    const uint64_t k = static_cast<uint64_t>(j) * static_cast<uint64_t>(world_) + static_cast<uint64_t>(rank_);
    Sample s = data_.samples[shard[static_cast<size_t>(j)]];
    sim::Rng rng = sim::Rng::stream(o_.seed, static_cast<uint64_t>(batch.step) * 131 + k);
    augment(s, c_, database_.entries.empty() ? nullptr : &database_, rng, bank_.objects.empty() ? nullptr : &bank_,
            negatives_.objects.empty() ? nullptr : &negatives_);
    batch.voxels.push_back(impl.voxelizer.voxelize(s.points, true, rng.next()));
    batch.targets.push_back(assign_targets(c_, impl.anchors, s.gt));
    batch.gt.push_back(std::move(s.gt));
    batch.keys.push_back(k);
  }
  return batch;
}

void Trainer::produce() {
  try {
    for (int epoch = static_cast<int>(start_step_ / steps_per_epoch_); epoch < c_.epochs && !stop_producer_; ++epoch) {
      const std::vector<size_t> shard = train::epoch_shard(data_.samples.size(), o_.seed, epoch, world_, rank_);
      for (long b = 0; b < steps_per_epoch_ && !stop_producer_; ++b) {
        if (epoch * steps_per_epoch_ + b < start_step_) continue;
        queue_.push(prepare_batch(epoch, b, shard));
      }
    }
  } catch (...) {
    producer_failure_ = std::current_exception();
  }
  PreparedBatch end;
  end.end = true;
  queue_.push(std::move(end));
}

void Trainer::stop_producer() {
  stop_producer_ = true;
  queue_.close();
  if (producer_.joinable()) producer_.join();
}

// One step: the batch to the device, forward, losses, backward, the gradients all-reduced (with the losses and
// whether any rank was asked to stop: every rank stops at the same step), clipping, the update.
void Trainer::train_step(const PreparedBatch& batch, int epoch, Clock::time_point step_start) {
  auto& impl = detector_->impl();
  auto& network = impl.network;
  auto phase_start = Clock::now();
  const auto phase = [&](double& seconds) {
    const auto now = Clock::now();
    seconds += std::chrono::duration<double>(now - phase_start).count();
    phase_start = now;
  };
  const double lr = learning_rate(c_, batch.step, total_steps_, epoch);
  set_lr(*optimizer_, lr);
  const net::VoxelBatch voxels = net::make_voxel_batch(batch.voxels, c_).to(device_, type_);
  const net::TargetBatch targets = net::make_target_batch(batch.targets).to(device_, type_);
  optimizer_->zero_grad();
  phase(phases_.batch);
  const net::FirstStageOutput out = network->forward(voxels);
  if (teacher_) teacher_->observe(voxels);
  phase(phases_.forward);
  std::vector<sim::Rng> roi_rngs;
  for (uint64_t key : batch.keys)
    roi_rngs.push_back(sim::Rng::stream(o_.seed, 2000003ULL + static_cast<uint64_t>(batch.step) * 131 + key));
  const net::Losses losses = net::detector_losses(*network, impl.anchors, out, targets, net::class_boxes(batch.gt),
                                                  roi_rngs, count_sum_, teacher_.get());
  phase(phases_.losses);
  losses.total.backward();
  phase(phases_.backward);
  StepLosses step_losses(losses);
  stop_requested_ = o_.cancel != nullptr && o_.cancel->load();
  if (parallel_) {
    std::vector<double> v = step_losses.values();
    v.push_back(stop_requested_ ? 1.0 : 0.0);
    v = parallel_->sum_gradients(parameters_, v);
    step_losses.set(v);
    stop_requested_ = v.back() > 0;
  }
  torch::nn::utils::clip_grad_norm_(parameters_, c_.grad_clip);
  optimizer_->step();
  phase(phases_.update);
  step_seconds_ += seconds_since(step_start);
  epoch_sums_.add(step_losses);
  interval_.add(step_losses);
  result_.step_losses.push_back(step_losses.total);
  ++steps_done_;
  const long step = batch.step + 1;
  if (lead_ && (step % 10 == 0 || step == total_steps_ || steps_done_ == 1)) report_progress(epoch, step, lr);
}

// The losses since the last report: a line of losses.csv, a point of the plot, the progress line, the callback.
void Trainer::report_progress(int epoch, long step, double lr) {
  const double elapsed = seconds_since(loop_start_);
  TrainProgress p;
  p.epoch = epoch, p.epochs = c_.epochs, p.step = step, p.steps = total_steps_;
  p.loss = interval_.mean(interval_.total), p.positive_cls = interval_.mean(interval_.pos);
  p.negative_cls = interval_.mean(interval_.neg), p.regression = interval_.mean(interval_.reg);
  p.direction = interval_.mean(interval_.dir), p.lr = lr;
  p.two_stage = c_.roi_head;
  p.roi_confidence = interval_.mean(interval_.roi_conf), p.roi_regression = interval_.mean(interval_.roi_reg);
  p.samples_per_second = static_cast<double>(steps_done_ * c_.batch_size * world_) / std::max(elapsed, 1e-9);
  p.eta_seconds = (total_steps_ - step) * elapsed / std::max<long>(1, steps_done_);
  char line[512];
  std::snprintf(line, sizeof(line), "%d,%ld,train,%.6f,%.6f,%.6f,%.6f,%.6f,%.6g,%s\n", epoch, step, p.loss,
                p.positive_cls, p.negative_cls, p.regression, p.direction, lr,
                roi_columns(p.roi_confidence, p.roi_regression).c_str());
  csv_ += line;
  train_points_.push_back({static_cast<double>(step) / steps_per_epoch_, p.loss, p.positive_cls, p.negative_cls,
                           p.regression, p.direction, p.roi_confidence, p.roi_regression});
  char roi[96] = "";
  if (c_.roi_head) std::snprintf(roi, sizeof(roi), " roi conf %.4f reg %.4f", p.roi_confidence, p.roi_regression);
  std::fprintf(stderr,
               "\repoch %d/%d step %ld/%ld loss %.4f (pos %.4f neg %.4f reg %.4f dir %.4f%s) lr %.2e %.1f "
               "samples/s ETA %ldm%02lds   ",
               epoch, c_.epochs, step, total_steps_, p.loss, p.positive_cls, p.negative_cls, p.regression, p.direction,
               roi, lr, p.samples_per_second, static_cast<long>(p.eta_seconds) / 60,
               static_cast<long>(p.eta_seconds) % 60);
  std::fflush(stderr);
  if (o_.on_progress) o_.on_progress(p);
  interval_ = LossSums{};
}

// The RoI head's two columns of losses.csv: empty for a one-stage model.
std::string Trainer::roi_columns(double confidence, double regression) const {
  if (!c_.roi_head) return ",";
  char cells[64];
  std::snprintf(cells, sizeof(cells), "%.6f,%.6f", confidence, regression);
  return cells;
}

// Whether the run stops here (early stopping); every rank learns rank 0's verdict in one collective.
bool Trainer::agreed_stop(bool stop) {
  if (!early_stopping_ || !parallel_) return stop;
  return parallel_->sum({stop ? 1.0 : 0.0})[0] > 0;
}

// Ends an epoch: checkpoints, validation, records; returns whether early stopping ends the run here. The other
// ranks go on to the next step's collectives and wait there for rank 0.
bool Trainer::finish_epoch(int epoch, long step) {
  EpochRecord rec;
  rec.epoch = epoch;
  rec.train_loss = epoch_sums_.mean(epoch_sums_.total);
  rec.seconds = seconds_since(epoch_start_);
  rec.samples = step * c_.batch_size * world_;
  epoch_sums_ = LossSums{};
  if (!lead_) {
    epoch_start_ = Clock::now();
    return agreed_stop(false);
  }
  checkpoint(epoch, step);
  detector_->save((fs::path(o_.out_dir) / ("epoch_" + std::to_string(epoch) + ".ckpt")).string(),
                  {epoch, step, o_.notes, world_});
  if (!o_.val.empty() && (epoch % o_.val_every == 0 || epoch == c_.epochs)) validate_epoch(rec, epoch, step);
  result_.epochs.push_back(rec);
  text::write_file_atomic(csv_path_, csv_);
  if (o_.on_epoch) o_.on_epoch(rec);
  train::write_loss_plot((fs::path(o_.out_dir) / "losses.png").string(), result_.epochs, train_points_);
  history_.push_back(rec);
  if (rec.validated) train::write_validation_plot((fs::path(o_.out_dir) / "validation.png").string(), history_);
  epoch_start_ = Clock::now();
  return agreed_stop(early_stopping_ && rec.validated && plateaued(history_, stop_rule_));
}

void Trainer::validate_epoch(EpochRecord& rec, int epoch, long step) {
  rec.validated = true;
  validation_losses(rec, epoch, step);
  validation_ap(rec, epoch);
}

// The validation frames' losses (no augmentation; the same RoI samples every epoch), a line of losses.csv.
void Trainer::validation_losses(EpochRecord& rec, int epoch, long step) {
  auto& impl = detector_->impl();
  auto& network = impl.network;
  const train::LoadedFrames val = train::load_frames(o_.val, c_, false);
  LossSums sums;
  {
    torch::NoGradGuard no_grad;
    network->eval();
    for (size_t i = 0; i < val.samples.size(); ++i) {
      const Sample& s = val.samples[i];
      std::vector<sim::Rng> rngs = {sim::Rng::stream(o_.seed, 7 + i)};
      const Voxels v = impl.voxelizer.voxelize(s.points, false, 0);
      const auto out = network->forward(net::make_voxel_batch({v}, c_).to(device_));
      sums.add(net::detector_losses(*network, impl.anchors, out,
                                    net::make_target_batch({assign_targets(c_, impl.anchors, s.gt)}).to(device_),
                                    net::class_boxes({s.gt}), rngs));
    }
    set_training_mode(*network, c_);
  }
  rec.val_loss = sums.mean(sums.total);
  rec.val_positive_cls = sums.mean(sums.pos), rec.val_negative_cls = sums.mean(sums.neg);
  rec.val_regression = sums.mean(sums.reg), rec.val_direction = sums.mean(sums.dir);
  char line[512];
  std::snprintf(line, sizeof(line), "%d,%ld,val,%.6f,%.6f,%.6f,%.6f,%.6f,,%s\n", epoch, step, rec.val_loss,
                rec.val_positive_cls, rec.val_negative_cls, rec.val_regression, rec.val_direction,
                roi_columns(sums.mean(sums.roi_conf), sums.mean(sums.roi_reg)).c_str());
  csv_ += line;
}

// The KITTI AP of every class on the validation frames (moderate, strict IoU), and the line that reports it.
void Trainer::validation_ap(EpochRecord& rec, int epoch) {
  const Validation v = validate_detector(*detector_, o_.val);
  set_training_mode(*detector_->impl().network, c_);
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

void Trainer::finish_result() {
  if (lead_) std::fprintf(stderr, "\n");
  result_.checkpoint = latest_;
  result_.seconds = seconds_since(run_start_);
  result_.steps = steps_done_;
  result_.step_seconds = step_seconds_;
  result_.phases = phases_;
  result_.samples = static_cast<double>(steps_done_) * c_.batch_size * world_;
  result_.world_size = world_;
  if (parallel_) {
    result_.collective_seconds = parallel_->stats().seconds;
    result_.allreduce_bytes_step = parallel_->stats().gradient_bytes_step;
    result_.allreduce_buckets_step = parallel_->stats().buckets_step;
  }
}

// Every stage before the first step, in order.
void Trainer::set_up() {
  check_options();
  set_compute_threads(o_.threads);
  connect_ranks();
  build_model();
  place_model();
  load_teacher();
  load_data();
  plan_steps();
  make_optimizer();
  csv_ = o_.resume && fs::exists(csv_path_) ? text::read_file(csv_path_)
                                            : "epoch,step,split,total,positive_cls,negative_cls,regression,direction,"
                                              "lr,roi_confidence,roi_regression\n";
  early_stopping_ = o_.early_stop.patience > 0 && !o_.val.empty();
  stop_rule_ = o_.early_stop;
  stop_rule_.min_epochs = std::max(stop_rule_.min_epochs, first_stoppable_epoch(c_));
  history_ = o_.earlier_epochs;
  auto& network = detector_->impl().network;
  set_training_mode(*network, c_);
  network->set_fused_training(!o_.reference);  // the fused kernels, or the autograd modules alone (reference)
  parameters_ = network->parameters();
  if (parallel_) count_sum_ = [this](const std::vector<double>& v) { return parallel_->sum(v); };
}

// The teacher's models (the checkpoint's and its ensemble partners) beside the student: same device and type, eval
// mode, on the student's voxel grid and anchors.
void Trainer::load_teacher() {
  if (o_.teacher.empty() != (c_.distill_alpha == 0)) {
    throw invalid_input(o_.teacher.empty() ? "train: distill_alpha > 0 needs --teacher CKPT"
                                           : "train: --teacher needs distill_alpha > 0 (--set distill_alpha=0.5)");
  }
  if (o_.teacher.empty()) return;
  teacher_detector_ = Detector::load(o_.teacher);
  teacher_ = std::make_unique<net::Teacher>();
  std::vector<Detector*> models = {teacher_detector_.get()};
  for (const auto& partner : teacher_detector_->impl().partners) models.push_back(partner.get());
  for (Detector* model : models) {
    Detector::Impl& t = model->impl();
    if (t.config.point_range != c_.point_range || t.config.voxel_size != c_.voxel_size ||
        t.anchors.boxes.size() != detector_->impl().anchors.boxes.size()) {
      throw invalid_input(o_.teacher + ": the teacher's voxel grid or anchors ('" + t.config.name +
                          "') are not the config's ('" + c_.name + "')");
    }
    model->set_device(device_.str());
    t.network->to(type_);
    t.network->eval();
    teacher_->models.push_back(t.network.get());
  }
  if (lead_)
    std::fprintf(stderr, "distilling from %s: %zu model(s), alpha %g\n", o_.teacher.c_str(), models.size(),
                 c_.distill_alpha);
}

// Steps until the last, a cancel or early stopping; each epoch finished as the next one's first batch arrives.
void Trainer::loop() {
  // VOXELD_TRAIN_TRACE=FILE: LibTorch's profiler on steps 3-6 of this run, as a Chrome trace.
  const char* trace_path = std::getenv("VOXELD_TRAIN_TRACE");
  std::unique_ptr<torch::autograd::profiler::RecordProfile> trace;
  if (parallel_) parallel_->reset_stats();  // the step loop's collectives only
  loop_start_ = epoch_start_ = last_checkpoint_ = Clock::now();
  int current_epoch = static_cast<int>(start_step_ / steps_per_epoch_) + 1;
  // A resumed run that had already plateaued (stopped early, then resumed) has nothing left to train.
  result_.stopped_early = early_stopping_ && plateaued(history_, stop_rule_);
  while (!result_.stopped_early) {
    if (trace_path != nullptr && lead_ && steps_done_ == 2)
      trace = std::make_unique<torch::autograd::profiler::RecordProfile>(std::string(trace_path));
    if (steps_done_ == 6) trace.reset();
    // A step's time: waiting for its batch, forward, backward, collectives, update; not the epoch's checkpoint
    // and validation.
    auto step_start = Clock::now();
    PreparedBatch batch = queue_.pop();
    if (batch.end) break;
    phases_.wait += seconds_since(step_start);
    const int epoch = static_cast<int>(batch.step / steps_per_epoch_) + 1;
    if (epoch != current_epoch) {
      const auto epoch_end = Clock::now();
      if (finish_epoch(current_epoch, batch.step)) {
        result_.stopped_early = true;
        break;
      }
      current_epoch = epoch;
      step_start += Clock::now() - epoch_end;
    }
    train_step(batch, epoch, step_start);
    const long step = batch.step + 1;
    if (lead_ && seconds_since(last_checkpoint_) > o_.checkpoint_minutes * 60) {
      checkpoint(epoch - 1, step);
      text::write_file_atomic(csv_path_, csv_);
      last_checkpoint_ = Clock::now();
    }
    if (stop_requested_) {
      checkpoint(epoch - 1, step);
      if (lead_) text::write_file_atomic(csv_path_, csv_);
      result_.cancelled = true;
      break;
    }
    if (step == total_steps_) {
      finish_epoch(epoch, step);
      break;
    }
  }
}

TrainResult Trainer::run() {
  set_up();
  producer_ = std::thread([this] { produce(); });
  {
    // Whatever leaves the loop, the producer is stopped and joined first.
    struct JoinProducer {
      Trainer& t;
      ~JoinProducer() { t.stop_producer(); }
    } join_producer{*this};
    loop();
  }
  if (producer_failure_) std::rethrow_exception(producer_failure_);
  finish_result();
  return result_;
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
    for (const std::string& id : train::split_ids(d, index)) {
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
  return Trainer(o).run();
}

}  // namespace voxeld
