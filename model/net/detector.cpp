// The network's orchestration: VoxelNet's stages in order, and the Detector (devices, detection, the second
// stage's boxes). The stages, losses and checkpoint I/O have files of their own (vfe, backbone_3d, backbone_2d,
// dense_head, roi_head, losses, checkpoint).
#include "net/detector.h"

#include <malloc.h>
#include <omp.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "common/error.h"
#include "detector/box_fusion.h"
#include "io/zip_archive.h"
#include "net/inference.h"
#include "net/stages.h"
#include "net/train_kernels.h"

#include <ATen/record_function.h>

namespace voxeld {

namespace net {

namespace {

double ms_since(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
}

}  // namespace

VoxelNetImpl::VoxelNetImpl(const DetectorConfig& c, int a) : config(c) {
  int bev_channels;
  if (c.vfe == VfeKind::HandcraftedBev) {
    bev_channels = c.grid()[2] + 2;
  } else {
    vfe = register_module("vfe", VoxelFeatureEncoder(c));
    if (c.middle == MiddleKind::Sparse) {
      backbone_3d_sparse = register_module("backbone_3d", MiddleSparse(c, vfe->out_channels));
      bev_channels = backbone_3d_sparse->out_channels * backbone_3d_sparse->out_depth;
    } else {
      backbone_3d = register_module("backbone_3d", MiddleConv3d(c, vfe->out_channels));
      bev_channels = backbone_3d->out_channels * backbone_3d->out_depth;
    }
  }
  backbone_2d = register_module("backbone_2d", Backbone2d(c, bev_channels));
  dense_head = register_module("dense_head", DenseHead(c, backbone_2d->out_channels, a));
  if (c.roi_head) {
    RoiHeadOptions o;
    o.grid = c.roi_grid;
    o.max_neighbours = c.roi_max_neighbours;
    o.max_pool = c.roi_max_pool;
    o.mlp = c.roi_mlp;
    o.fc = c.roi_fc;
    o.dropout = c.roi_dropout;
    o.point_features = c.roi_point_features;
    roi_head = register_module("roi_head", RoiHead(roi_levels_of(c), o));
    if (c.roi_stages > 1) {
      roi_cascade = torch::nn::ModuleList();
      for (int k = 1; k < c.roi_stages; ++k) roi_cascade->push_back(RoiHead(roi_levels_of(c), o));
      register_module("roi_cascade", roi_cascade);
    }
  }
}

size_t VoxelNetImpl::roi_stage_count() const {
  return !roi_head ? 0 : 1 + (roi_cascade ? roi_cascade->size() : 0);
}

RoiHeadImpl& VoxelNetImpl::roi_stage(size_t stage) {
  if (stage >= roi_stage_count())
    throw invalid_input("second stage: RoI stage " + std::to_string(stage + 1) + " of " +
                        std::to_string(roi_stage_count()));
  return stage == 0 ? *roi_head : *roi_cascade[stage - 1]->as<RoiHeadImpl>();
}

void VoxelNetImpl::set_fused_training(bool on) {
  if (vfe) vfe->fused_training = on;
  for (size_t k = 0; k < roi_stage_count(); ++k) roi_stage(k).fused_training = on;
  if (backbone_3d_sparse) {
    for (const auto& level : backbone_3d_sparse->levels)
      for (const auto& block : *level) block->as<SparseConvBlock>()->fused_training = on;
    if (backbone_3d_sparse->conv_out) backbone_3d_sparse->conv_out->fused_training = on;
  }
}

RoiHeadOutput VoxelNetImpl::second_stage(const FirstStageOutput& first, const torch::Tensor& rois,
                                         const torch::Tensor& roi_batch, size_t stage) {
  if (!roi_head) throw invalid_input("second stage: the config has no roi_head");
  const torch::Tensor points = config.roi_point_features
                                   ? roi_point_feature_tensor(first.points, rois, roi_batch, config.roi_grid)
                                   : torch::Tensor();
  return roi_stage(stage).forward(first.levels, rois, roi_batch, points);
}

FirstStageOutput VoxelNetImpl::forward(const VoxelBatch& batch, std::array<double, 4>* ms) {
  return forward_with(
      batch, ms,
      {[&](const VoxelBatch& b) { return vfe(b); },
       [&](const VfeOutput& f, const VoxelBatch& b) {
         return backbone_3d_sparse ? backbone_3d_sparse(f, b) : backbone_3d(f, b);
       },
       [&](const BevMap& bev) { return backbone_2d(bev); }, [&](const Backbone2dOutput& f) { return dense_head(f); }});
}

namespace {

// The real points of a voxel batch as (P, 4) float32 CPU rows [frame, x, y, z].
torch::Tensor voxel_points(const VoxelBatch& batch) {
  torch::NoGradGuard no_grad;
  const auto mask = batch.mask.squeeze(2).to(torch::kCPU) > 0;                                    // (V, T)
  const auto xyz = batch.features.narrow(2, 0, 3).to(torch::kCPU, torch::kFloat32);               // (V, T, 3)
  const auto frame = batch.coords.select(1, 0).to(torch::kFloat32).unsqueeze(1).expand_as(mask);  // (V, T)
  return torch::cat({frame.unsqueeze(2), xyz}, 2).index({mask});                                  // (P, 4)
}

}  // namespace

FirstStageOutput VoxelNetImpl::forward_with(const VoxelBatch& batch, std::array<double, 4>* ms, const Stages& stages) {
  auto t = std::chrono::steady_clock::now();
  FirstStageOutput result;
  BevMap bev;
  if (config.vfe == VfeKind::HandcraftedBev) {
    bev.map = batch.bev;
    if (ms) (*ms)[0] = 0, (*ms)[1] = ms_since(t);
  } else {
    const VfeOutput features = [&] {
      RECORD_FUNCTION("voxeld::vfe", c10::ArrayRef<c10::IValue>{});
      return stages.vfe(batch);
    }();
    if (ms) (*ms)[0] = ms_since(t);
    t = std::chrono::steady_clock::now();
    const Backbone3dOutput volume = [&] {
      RECORD_FUNCTION("voxeld::backbone_3d", c10::ArrayRef<c10::IValue>{});
      return stages.backbone_3d(features, batch);
    }();
    // map_to_bev: fold the height axis into channels.
    const auto& v = volume.volume;
    bev.map = v.reshape({v.size(0), v.size(1) * v.size(2), v.size(3), v.size(4)});
    if (config.roi_head) {
      for (int l : config.roi_levels) result.levels.push_back(volume.levels.at(static_cast<size_t>(l - 1)));
    }
    if (config.roi_point_features) result.points = voxel_points(batch);
    if (ms) (*ms)[1] = ms_since(t);
  }
  t = std::chrono::steady_clock::now();
  const Backbone2dOutput features = [&] {
    RECORD_FUNCTION("voxeld::backbone_2d", c10::ArrayRef<c10::IValue>{});
    return stages.backbone_2d(bev);
  }();
  if (ms) (*ms)[2] = ms_since(t);
  t = std::chrono::steady_clock::now();
  result.head = stages.dense_head(features);
  if (ms) (*ms)[3] = ms_since(t);
  return result;
}

}  // namespace net

void set_compute_threads(int threads) {
  // Keep freed tensor memory in the heap: by default glibc returns every block over 128 KB to the OS and faults
  // it in again on the next forward pass, which cost 4x the network's own time (342 vs 78 ms a frame).
  mallopt(M_MMAP_THRESHOLD, 32 * 1024 * 1024);
  mallopt(M_TRIM_THRESHOLD, 512 * 1024 * 1024);
  torch::set_num_threads(std::max(1, threads));
  omp_set_num_threads(std::max(1, threads));
}

Detector::Detector(const DetectorConfig& config, uint64_t seed) {
  config.validate();
  torch::manual_seed(seed);
  impl_ = std::make_unique<Impl>(config);
}

Detector::~Detector() = default;

const DetectorConfig& Detector::config() const {
  return impl_->config;
}
const AnchorSet& Detector::anchors() const {
  return impl_->anchors;
}

namespace {

torch::Device parse_device(const std::string& name) {
  torch::Device device = torch::kCPU;
  if (name == "cuda" || name.rfind("cuda:", 0) == 0) {
    long index = 0;
    if (name.size() > 5) {
      char* end = nullptr;
      index = std::strtol(name.c_str() + 5, &end, 10);
      if (*end != '\0' || index < 0 || index > 1023) throw invalid_input("--device '" + name + "': expected cuda:N");
    } else if (name.size() == 5) {
      throw invalid_input("--device '" + name + "': expected cuda:N");
    }
    if (!torch::cuda::is_available()) {
      throw Error(Error::Kind::Unsupported, "--device " + name +
                                                ": this voxeld's LibTorch has no CUDA or sees no GPU (Debian's "
                                                "libtorch-dev is a CPU build); use --device cpu");
    }
    if (index >= static_cast<long>(torch::cuda::device_count())) {
      throw Error(Error::Kind::Unsupported,
                  "--device " + name + ": LibTorch sees " + std::to_string(torch::cuda::device_count()) + " GPU(s)");
    }
    device = torch::Device(torch::kCUDA, static_cast<c10::DeviceIndex>(index));
  } else if (name != "cpu") {
    throw invalid_input("--device '" + name + "': expected cpu, cuda or cuda:N");
  }
  return device;
}

}  // namespace

void Detector::check_device(const std::string& name) {
  parse_device(name);
}

void Detector::set_device(const std::string& name) {
  const torch::Device device = parse_device(name);
  impl_->device = device;
  impl_->network->to(device);
  impl_->plan.reset();  // the plan is the CPU's; it is built again (or skipped) on the next detection
  for (const auto& partner : impl_->partners) partner->set_device(name);
}

std::unique_ptr<Detector> Detector::ensemble(std::unique_ptr<Detector> first, std::unique_ptr<Detector> second) {
  if (!first || !second) throw invalid_input("an ensemble needs two models");
  if (first->ensemble_size() > 1 || second->ensemble_size() > 1)
    throw invalid_input("an ensemble is of two single models; one of these is an ensemble already");
  const DetectorConfig &a = first->config(), &b = second->config();
  auto names = [](const DetectorConfig& c) {
    std::string s;
    for (const auto& k : c.classes) s += (s.empty() ? "" : ",") + k.name;
    return s;
  };
  if (names(a) != names(b))
    throw invalid_input("an ensemble's models must detect the same classes in the same order: " + names(a) +
                        " against " + names(b));
  if (a.point_range != b.point_range)
    throw invalid_input("an ensemble's models must see the same point range (both crop the cloud alike)");
  second->set_device(first->device());
  first->impl_->partners.push_back(std::move(second));
  return first;
}

int Detector::ensemble_size() const {
  return 1 + static_cast<int>(impl_->partners.size());
}

std::string Detector::device() const {
  return impl_->device.str();
}

int64_t Detector::parameter_count() const {
  int64_t n = 0;
  for (const auto& p : impl_->network->parameters()) n += p.numel();
  for (const auto& partner : impl_->partners) n += partner->parameter_count();
  return n;
}

double network_gflops(const DetectorConfig& c, int voxels) {
  const auto g = c.grid();
  double flops = 0;
  if (c.vfe != VfeKind::HandcraftedBev) {
    const double rows = static_cast<double>(voxels) * c.max_points_per_voxel;
    int in = 7;
    const size_t layers = c.vfe == VfeKind::Single ? 1 : c.vfe_channels.size();
    for (size_t i = 0; i < layers; ++i) flops += 2 * rows * in * (c.vfe_channels[i] / 2), in = c.vfe_channels[i];
    flops += 2 * rows * in * c.vfe_out;
  }
  int channels, depth = g[2];
  const double plane = static_cast<double>(g[0]) * g[1];
  if (c.vfe == VfeKind::HandcraftedBev) {
    channels = g[2] + 2, depth = 1;
  } else if (c.middle == MiddleKind::Conv3d) {
    int cin = c.vfe_out;
    const int strides[3] = {2, 1, 2}, pads[3] = {1, 0, 1};
    for (int k = 0; k < 3; ++k) {
      depth = (depth + 2 * pads[k] - 3) / strides[k] + 1;
      flops += 2.0 * depth * plane * cin * c.middle_channels[static_cast<size_t>(k)] * 27;
      cin = c.middle_channels[static_cast<size_t>(k)];
    }
    channels = cin;
  } else if (c.middle == MiddleKind::Sparse) {
    // Work at the active sites only: counted as if every level kept the voxel count (an upper bound; the strided
    // levels merge sites) and every kernel offset found a neighbour (submanifold: fewer).
    const auto& m = c.middle_channels;
    const double v = voxels;
    int cin = c.vfe == VfeKind::Mean ? 4 : c.vfe_out;
    for (size_t k = 0; k < m.size(); ++k) {
      flops += 2.0 * v * 27 * (cin * m[k] + (c.middle_subm - (k == 0 ? 1 : 0)) * m[k] * m[k]);
      cin = m[k];
      if (k > 0) depth = (depth - 1) / 2 + 1;
    }
    channels = m.back();
    if (c.middle_out > 0) {
      flops += 2.0 * v * 3 * m.back() * c.middle_out;
      channels = c.middle_out;
      depth = (depth - 3) / 2 + 1;
    }
  } else {
    channels = c.vfe_out;
  }
  int in = channels * depth, stride = c.bev_stride(), concat = 0;
  for (size_t b = 0; b < c.rpn_layers.size(); ++b) {
    stride *= c.rpn_strides[b];
    const double cells = plane / (static_cast<double>(stride) * stride);
    const int f = c.rpn_filters[b];
    flops += 2.0 * cells * in * f * 9 + 2.0 * cells * f * f * 9 * (c.rpn_layers[b] - 1);
    const int up = c.rpn_upsample_strides[b];
    flops += 2.0 * cells * f * c.rpn_upsample_filters[b] * up * up;
    concat += c.rpn_upsample_filters[b];
    in = f;
  }
  const double head_cells = plane / (static_cast<double>(c.feature_stride()) * c.feature_stride());
  const int anchors = static_cast<int>(c.classes.size() * c.anchor_rotations.size());
  flops += 2.0 * head_cells * concat * anchors * (1 + 7 + (c.direction_classifier ? 2 : 0));
  for (int stage = 0; c.roi_head && stage < c.roi_stages; ++stage) {
    // Each RoI head on proposals_test.post RoIs, every grid point with all its neighbours (an upper bound).
    const double points = static_cast<double>(c.proposals_test.post) * c.roi_grid * c.roi_grid * c.roi_grid;
    for (const net::RoiLevel& l : net::roi_levels_of(c))
      flops += 2.0 * points * c.roi_max_neighbours * ((3 + l.channels) * c.roi_mlp + c.roi_mlp * c.roi_mlp);
    double in_fc = points / c.proposals_test.post * c.roi_mlp * static_cast<double>(c.roi_levels.size());
    for (int w : c.roi_fc) flops += 2.0 * c.proposals_test.post * in_fc * w, in_fc = w;
    flops += 2.0 * c.proposals_test.post * in_fc * 8;
  }
  return flops / 1e9;
}

double measure_conv_gflops() {
  torch::NoGradGuard no_grad;
  auto conv = torch::nn::Conv2d(torch::nn::Conv2dOptions(64, 64, 3).padding(1).bias(false));
  const auto x = torch::randn({2, 64, 128, 128});
  conv->forward(x);
  const auto start = std::chrono::steady_clock::now();
  const int runs = 10;
  for (int i = 0; i < runs; ++i) conv->forward(x);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() / runs;
  return 2.0 * 2 * 128 * 128 * 64 * 64 * 9 / seconds / 1e9;
}

std::unique_ptr<Detector> Detector::with_point_range(const std::array<double, 6>& point_range) const {
  DetectorConfig c = impl_->config;
  c.point_range = point_range;
  auto copy = std::make_unique<Detector>(c);
  torch::NoGradGuard no_grad;
  // Parameters and buffers (BatchNorm's running statistics) by name: the two networks have the same modules.
  const auto source = impl_->network->named_parameters(true);
  for (auto& p : copy->impl_->network->named_parameters(true)) p.value().copy_(source[p.key()]);
  const auto buffers = impl_->network->named_buffers(true);
  for (auto& b : copy->impl_->network->named_buffers(true)) b.value().copy_(buffers[b.key()]);
  copy->set_device(device());
  for (const auto& partner : impl_->partners) copy = ensemble(std::move(copy), partner->with_point_range(point_range));
  return copy;
}

int Detector::last_voxel_count() const {
  return impl_->last_voxels;
}

double Detector::benchmark_train_step(const std::vector<PointCloud>& points,
                                      const std::vector<std::vector<GroundTruth>>& gt) {
  if (!impl_->partners.empty()) throw invalid_input("benchmark_train_step trains one model, not an ensemble");
  auto& net = impl_->network;
  net->train();
  std::vector<Voxels> voxels;
  std::vector<AnchorTargets> targets;
  for (size_t i = 0; i < points.size(); ++i) {
    voxels.push_back(impl_->voxelizer.voxelize(points[i], true, i));
    targets.push_back(assign_targets(impl_->config, impl_->anchors, gt[i]));
  }
  torch::optim::SGD sgd(net->parameters(), torch::optim::SGDOptions(1e-4));
  sgd.zero_grad();
  const auto out = net->forward(net::make_voxel_batch(voxels, impl_->config));
  std::vector<sim::Rng> rngs;
  for (size_t i = 0; i < points.size(); ++i) rngs.push_back(sim::Rng::stream(1, i));
  const net::Losses l =
      net::detector_losses(*net, impl_->anchors, out, net::make_target_batch(targets), net::class_boxes(gt), rngs);
  l.total.backward();
  sgd.step();
  return l.total.item<double>();
}

namespace {

// The score threshold a cloud's fused boxes are kept at: its options', or the model's.
double fused_threshold(const DetectOptions& o, const DetectorConfig& c) {
  return o.score_threshold >= 0 ? o.score_threshold : c.score_threshold;
}

// Two box sets of one cloud (two views, or two models) fused (detector/box_fusion.h), those scoring at least
// `threshold` kept, at most the config's nms_post.
std::vector<Detection> fuse_detections(const std::vector<ScoredBox>& a, const std::vector<ScoredBox>& b,
                                       double threshold, const DetectorConfig& c) {
  std::vector<Detection> out;
  for (const ScoredBox& f : fuse_two_views(a, b, 0.5)) {
    if (f.score < threshold || static_cast<int>(out.size()) >= c.nms_post) continue;
    out.push_back(detection_of(f, c));
  }
  return out;
}

std::vector<ScoredBox> scored_boxes_of(const std::vector<Detection>& dets) {
  std::vector<ScoredBox> out;
  for (const Detection& d : dets) out.push_back(scored_box_of(d));
  return out;
}

}  // namespace

std::vector<Detection> Detector::detect(const PointCloud& points, StageTimes* times, const DetectOptions& options) {
  return detect_batch({&points}, {options}, times)[0];
}

std::vector<std::vector<Detection>> Detector::detect_batch(const std::vector<const PointCloud*>& clouds,
                                                           const std::vector<DetectOptions>& options,
                                                           StageTimes* times) {
  if (clouds.empty() || clouds.size() != options.size())
    throw invalid_input("detect_batch: one DetectOptions a cloud, at least one cloud");
  if (impl_->partners.empty()) return detect_alone(clouds, options, times);
  // An ensemble: each model at half the threshold, so that a car one model scores low still finds its partner;
  // the threshold applies to the fused score.
  const DetectorConfig& c = impl_->config;
  std::vector<DetectOptions> half = options;
  for (size_t i = 0; i < clouds.size(); ++i) half[i].score_threshold = fused_threshold(options[i], c) / 2;
  // One after the other: two 1-thread passes side by side (each on one of the 2 cores) measured slower, 57.6
  // against 55.5 ms a real-mix frame (BM_RealMix/cpu_real_roi_pair_2threads, session 22).
  StageTimes mine, theirs;
  std::vector<std::vector<Detection>> found = detect_alone(clouds, half, &mine);
  const std::vector<std::vector<Detection>> other = impl_->partners[0]->detect_alone(clouds, half, &theirs);
  const auto t = std::chrono::steady_clock::now();
  for (size_t i = 0; i < clouds.size(); ++i)
    found[i] = fuse_detections(scored_boxes_of(found[i]), scored_boxes_of(other[i]), fused_threshold(options[i], c), c);
  if (times != nullptr) {
    *times = mine;
    *times += theirs;
    times->postprocess += net::ms_since(t);
  }
  return found;
}

std::vector<std::vector<Detection>> Detector::detect_alone(const std::vector<const PointCloud*>& clouds,
                                                           const std::vector<DetectOptions>& options,
                                                           StageTimes* times) {
  std::vector<size_t> flipped;
  for (size_t i = 0; i < clouds.size(); ++i)
    if (options[i].test_time_flip) flipped.push_back(i);
  if (flipped.empty()) return detect_views(clouds, options, times);
  // The mirror images join the batch; each view at half the threshold, so that a car one view scores low still
  // finds its partner.
  std::vector<PointCloud> mirrors;
  mirrors.reserve(flipped.size());
  std::vector<const PointCloud*> views = clouds;
  std::vector<DetectOptions> view_options = options;
  for (size_t i : flipped) {
    mirrors.push_back(mirror_y(*clouds[i]));
    views.push_back(&mirrors.back());
    view_options.push_back(options[i]);
  }
  const DetectorConfig& c = impl_->config;
  // Each view at half the fused boxes' threshold.
  for (size_t k = 0; k < flipped.size(); ++k) {
    const double half = fused_threshold(options[flipped[k]], c) / 2;
    view_options[flipped[k]].score_threshold = half;
    view_options[clouds.size() + k].score_threshold = half;
  }
  std::vector<std::vector<Detection>> found = detect_views(views, view_options, times);
  const auto t = std::chrono::steady_clock::now();
  for (size_t k = 0; k < flipped.size(); ++k) {
    const size_t i = flipped[k];
    std::vector<ScoredBox> mirrored = scored_boxes_of(found[clouds.size() + k]);
    for (ScoredBox& b : mirrored) b.box = mirror_y(b.box);
    found[i] = fuse_detections(scored_boxes_of(found[i]), mirrored, fused_threshold(options[i], c), c);
  }
  found.resize(clouds.size());
  if (times != nullptr) times->postprocess += net::ms_since(t);
  return found;
}

std::vector<std::vector<Detection>> Detector::detect_views(const std::vector<const PointCloud*>& clouds,
                                                           const std::vector<DetectOptions>& options,
                                                           StageTimes* times) {
  torch::NoGradGuard no_grad;
  impl_->network->eval();
  auto t = std::chrono::steady_clock::now();
  std::vector<Voxels> voxels;
  for (const PointCloud* cloud : clouds) voxels.push_back(impl_->voxelizer.voxelize(*cloud, false, 0));
  impl_->last_voxels = voxels.back().num_voxels;
  const net::VoxelBatch batch = net::make_voxel_batch(voxels, impl_->config).to(impl_->device);
  const double voxelize_ms = net::ms_since(t);
  std::array<double, 4> stage{};
  // The folded, fused inference plan unless a cloud asks for the reference modules (or the weights are not
  // float32 on the CPU); built again whenever the weights have changed since it was built.
  const bool reference =
      std::any_of(options.begin(), options.end(), [](const DetectOptions& o) { return o.reference; }) ||
      !net::InferencePlan::supports(*impl_->network);
  if (!reference && (!impl_->plan || !impl_->plan->matches(*impl_->network)))
    impl_->plan = std::make_shared<net::InferencePlan>(*impl_->network);
  const net::FirstStageOutput out =
      reference ? impl_->network->forward(batch, &stage) : impl_->plan->forward(batch, &stage);
  t = std::chrono::steady_clock::now();
  const DetectorConfig& model = impl_->config;
  std::vector<DetectorConfig> configs(clouds.size(), model);  // each cloud's post-processing settings
  std::vector<std::vector<Detection>> detections(clouds.size());
  std::vector<std::vector<Detection>> proposals(clouds.size());
  bool refine = false;  // some cloud goes through the second stage
  for (size_t i = 0; i < clouds.size(); ++i) {
    DetectorConfig& c = configs[i];
    if (options[i].score_threshold >= 0) c.score_threshold = options[i].score_threshold;
    if (options[i].nms_iou >= 0) c.nms_iou = options[i].nms_iou;
    const auto frame = static_cast<int64_t>(i);
    if (model.roi_head && !options[i].first_stage_only) {
      proposals[i] = net::proposals_of(c, impl_->anchors, out.head, frame, model.proposals_test);
      refine = true;
    } else {
      detections[i] = decode_detections(c, impl_->anchors, out.head, frame);
    }
  }
  double post_ms = net::ms_since(t), roi_ms = 0;
  if (refine) {
    t = std::chrono::steady_clock::now();
    std::vector<std::vector<Box3D>> rois(clouds.size());
    for (size_t i = 0; i < clouds.size(); ++i)
      for (const Detection& d : proposals[i]) rois[i].push_back(d.box);
    const net::RoiBatch roi_batch = net::roi_batch_of(rois);
    const net::RoiStageRunner run = [&](const torch::Tensor& boxes, const torch::Tensor& batch, size_t stage) {
      return reference ? impl_->network->second_stage(out, boxes, batch, stage)
                       : impl_->plan->second_stage(out, boxes, batch, stage);
    };
    net::RoiHeadOutput refinement;
    if (roi_batch.rois.size(0) > 0) {
      refinement = run(roi_batch.rois, roi_batch.batch, 0);
      if (impl_->network->roi_stage_count() > 1)
        refinement = net::run_cascade(impl_->network->roi_stage_count(), proposals, refinement, run);
    }
    roi_ms = net::ms_since(t);
    t = std::chrono::steady_clock::now();
    int64_t row = 0;
    for (size_t i = 0; i < clouds.size(); ++i) {
      if (proposals[i].empty()) continue;
      detections[i] = net::refine_detections(configs[i], proposals[i], refinement, row);
      row += static_cast<int64_t>(proposals[i].size());
    }
    post_ms += net::ms_since(t);
  }
  if (times != nullptr) *times = {voxelize_ms, stage[0], stage[1], stage[2], stage[3], roi_ms, post_ms};
  return detections;
}

net::RoiBatch net::roi_batch_of(const std::vector<std::vector<Box3D>>& rois_per_frame) {
  std::vector<float> boxes;
  std::vector<int64_t> frames;
  for (size_t f = 0; f < rois_per_frame.size(); ++f) {
    for (const Box3D& b : rois_per_frame[f]) {
      for (double v : b.as_array()) boxes.push_back(static_cast<float>(v));
      frames.push_back(static_cast<int64_t>(f));
    }
  }
  const auto r = static_cast<int64_t>(frames.size());
  return {torch::from_blob(boxes.data(), {r, 7}, torch::kFloat32).clone(),
          torch::from_blob(frames.data(), {r}, torch::kInt64).clone()};
}

net::RoiHeadOutput net::run_cascade(size_t stages, std::vector<std::vector<Detection>>& proposals, RoiHeadOutput out,
                                    const RoiStageRunner& run) {
  torch::Tensor probability_sum = torch::sigmoid(out.confidence).to(torch::kCPU, torch::kFloat64);  // (R,)
  for (size_t k = 1; k < stages; ++k) {
    // Each RoI's box refined as refine_detections decodes it: the next stage's RoI.
    const auto residual = out.residual.to(torch::kCPU, torch::kFloat32).contiguous();  // (R, 7)
    const float* r = residual.data_ptr<float>();
    std::vector<std::vector<Box3D>> boxes(proposals.size());
    int64_t row = 0;
    for (size_t f = 0; f < proposals.size(); ++f)
      for (Detection& p : proposals[f]) {
        std::array<float, 7> delta;
        std::copy(r + row * 7, r + row * 7 + 7, delta.begin());
        p.box = decode_roi_residual(p.box, delta);
        boxes[f].push_back(p.box);
        ++row;
      }
    const RoiBatch batch = roi_batch_of(boxes);
    out = run(batch.rois.to(out.residual.device()), batch.batch.to(out.residual.device()), k);
    probability_sum = probability_sum + torch::sigmoid(out.confidence).to(torch::kCPU, torch::kFloat64);
  }
  const auto mean = (probability_sum / static_cast<double>(stages)).clamp(1e-7, 1 - 1e-7);
  out.confidence = (torch::log(mean) - torch::log1p(-mean)).to(out.confidence.scalar_type());  // logit of the mean
  return out;
}

std::vector<Detection> net::refine_detections(const DetectorConfig& c, const std::vector<Detection>& proposals,
                                              const RoiHeadOutput& out, int64_t first_row) {
  const auto n = static_cast<int64_t>(proposals.size());
  if (n == 0) return {};
  const auto scores = torch::sigmoid(out.confidence.narrow(0, first_row, n)).to(torch::kCPU).contiguous();   // (n,)
  const auto residual = out.residual.narrow(0, first_row, n).to(torch::kCPU, torch::kFloat32).contiguous();  // (n, 7)
  const float* s = scores.data_ptr<float>();
  const float* r = residual.data_ptr<float>();
  std::vector<ScoredBox> boxes;
  for (int64_t i = 0; i < n; ++i) {
    if (!(s[i] >= c.score_threshold)) continue;
    std::array<float, 7> delta;
    std::copy(r + i * 7, r + i * 7 + 7, delta.begin());
    const Detection& p = proposals[static_cast<size_t>(i)];
    boxes.push_back({decode_roi_residual(p.box, delta), s[i], p.class_index});
  }
  std::vector<Detection> detections;
  for (const ScoredBox& b : rotated_nms(std::move(boxes), c.nms_iou, c.nms_post)) {
    detections.push_back(detection_of(b, c));
  }
  return detections;
}

}  // namespace voxeld
