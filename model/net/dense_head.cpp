// dense_head: the anchor head's convolutions and its boxes decoded (detections, the second stage's proposals).
#include <algorithm>
#include <unordered_map>

#include "detector/results.h"
#include "net/stages.h"

namespace voxeld {

namespace net {

DenseHeadImpl::DenseHeadImpl(const DetectorConfig& c, int in, int a) : per_location(a) {
  cls = register_module("cls", torch::nn::Conv2d(torch::nn::Conv2dOptions(in, a, 1)));
  reg = register_module("reg", torch::nn::Conv2d(torch::nn::Conv2dOptions(in, a * 7, 1)));
  if (c.direction_classifier) dir = register_module("dir", torch::nn::Conv2d(torch::nn::Conv2dOptions(in, a * 2, 1)));
  // A prior of 1% foreground, so the first steps are not swamped by the negatives (RetinaNet's initialisation).
  torch::NoGradGuard no_grad;
  cls->bias.fill_(-std::log((1 - 0.01) / 0.01));
  torch::nn::init::normal_(reg->weight, 0, 0.001);
  reg->bias.zero_();
}

HeadOutput DenseHeadImpl::forward(const Backbone2dOutput& f) {
  const auto b = f.features.size(0);
  HeadOutput out;
  out.cls = cls(f.features).permute({0, 2, 3, 1}).reshape({b, -1});              // (B, H'W'A)
  out.reg = reg(f.features).permute({0, 2, 3, 1}).reshape({b, -1, 7});           // (B, H'W'A, 7)
  if (dir) out.dir = dir(f.features).permute({0, 2, 3, 1}).reshape({b, -1, 2});  // (B, H'W'A, 2)
  return out;
}

HeadOutput DenseHeadImpl::classify(const Backbone2dOutput& f) const {
  HeadOutput out;
  out.cls = torch::conv2d(f.features, cls->weight, cls->bias).permute({0, 2, 3, 1}).reshape({f.features.size(0), -1});
  out.features = f.features;  // (B, C, H', W')
  out.lazy = this;
  return out;
}

void DenseHeadImpl::regress_at(const HeadOutput& out, int64_t b, const std::vector<int64_t>& anchors, float* reg7,
                               int64_t* dir_bin) const {
  if (anchors.empty()) return;
  const int64_t a = per_location, c = out.features.size(1), hw = out.features.size(2) * out.features.size(3);
  // The anchors' locations, each once: one row of features a location, all its anchors' outputs from it.
  std::vector<int64_t> locations, row(anchors.size());
  std::unordered_map<int64_t, int64_t> row_of;
  for (size_t i = 0; i < anchors.size(); ++i) {
    const auto [it, added] = row_of.emplace(anchors[i] / a, static_cast<int64_t>(locations.size()));
    if (added) locations.push_back(anchors[i] / a);
    row[i] = it->second;
  }
  const auto index = torch::from_blob(locations.data(), {static_cast<int64_t>(locations.size())}, torch::kInt64);
  const auto x = out.features[b].reshape({c, hw}).index_select(1, index.to(out.features.device())).t();  // (L, C)
  const auto r = torch::addmm(reg->bias, x, reg->weight.reshape({a * 7, c}).t()).to(torch::kCPU).contiguous();
  const float* rp = r.data_ptr<float>();  // (L, A * 7): anchor k of a location at columns 7k .. 7k + 6
  for (size_t i = 0; i < anchors.size(); ++i) {
    const float* from = rp + row[i] * a * 7 + (anchors[i] % a) * 7;
    std::copy(from, from + 7, reg7 + i * 7);
  }
  if (dir_bin == nullptr || !dir) return;
  const auto d = torch::addmm(dir->bias, x, dir->weight.reshape({a * 2, c}).t()).to(torch::kCPU).contiguous();
  const float* dp = d.data_ptr<float>();  // (L, A * 2)
  for (size_t i = 0; i < anchors.size(); ++i) {
    const float* logits = dp + row[i] * a * 2 + (anchors[i] % a) * 2;
    dir_bin[i] = logits[1] > logits[0] ? 1 : 0;  // argmax, the first on a tie
  }
}

}  // namespace net

std::vector<Detection> net::decode_detections(const DetectorConfig& c, const AnchorSet& anchors, const HeadOutput& out,
                                              int64_t batch_index) {
  // Read as float32 whatever the network's type (a float64 run's proposals are float32 boxes, as the served ones).
  const auto scores = torch::sigmoid(out.cls[batch_index]).to(torch::kCPU, torch::kFloat32).contiguous();  // (N,)
  const auto n = scores.size(0);
  const float* s = scores.data_ptr<float>();
  std::vector<int64_t> candidates;
  for (int64_t i = 0; i < n; ++i)
    if (s[i] >= c.score_threshold) candidates.push_back(i);
  // The nms_pre best.
  if (static_cast<int>(candidates.size()) > c.nms_pre) {
    std::partial_sort(candidates.begin(), candidates.begin() + c.nms_pre, candidates.end(),
                      [&](int64_t a, int64_t b) { return s[a] > s[b]; });
    candidates.resize(static_cast<size_t>(c.nms_pre));
  }
  // Each candidate's residuals and direction bin: read from the head's full outputs, or computed for the
  // candidates alone (HeadOutput::lazy).
  std::vector<float> residuals(candidates.size() * 7);
  std::vector<int64_t> bins;
  if (out.lazy != nullptr) {
    if (c.direction_classifier) bins.resize(candidates.size());
    out.lazy->regress_at(out, batch_index, candidates, residuals.data(), bins.empty() ? nullptr : bins.data());
  } else {
    const auto reg = out.reg[batch_index].to(torch::kCPU, torch::kFloat32).contiguous();
    const float* r = reg.data_ptr<float>();
    torch::Tensor dir;  // (N,) int64
    if (out.dir.defined()) dir = out.dir[batch_index].argmax(1).to(torch::kCPU).contiguous();
    const int64_t* d = dir.defined() ? dir.data_ptr<int64_t>() : nullptr;
    for (size_t k = 0; k < candidates.size(); ++k) {
      std::copy(r + candidates[k] * 7, r + candidates[k] * 7 + 7, residuals.begin() + static_cast<long>(k * 7));
      if (d != nullptr) bins.push_back(d[candidates[k]]);
    }
  }
  std::vector<ScoredBox> boxes;
  for (size_t k = 0; k < candidates.size(); ++k) {
    const int64_t i = candidates[k];
    std::array<float, 7> delta;
    std::copy(residuals.begin() + static_cast<long>(k * 7), residuals.begin() + static_cast<long>(k * 7 + 7),
              delta.begin());
    Box3D box = decode_box(delta, anchors.boxes[static_cast<size_t>(i)]);
    if (!bins.empty()) box.heading = resolve_heading(box.heading, static_cast<int>(bins[k]));
    boxes.push_back({box, s[i], anchors.class_of[static_cast<size_t>(i)]});
  }
  std::vector<Detection> detections;
  for (const ScoredBox& b : rotated_nms(std::move(boxes), c.nms_iou, c.nms_post)) {
    detections.push_back(detection_of(b, c));
  }
  return detections;
}

std::vector<Detection> net::proposals_of(const DetectorConfig& c, const AnchorSet& anchors, const HeadOutput& out,
                                         int64_t batch_index, const DetectorConfig::Proposals& settings) {
  torch::NoGradGuard no_grad;
  HeadOutput detached{out.cls.detach(), out.reg.defined() ? out.reg.detach() : torch::Tensor(),
                      out.dir.defined() ? out.dir.detach() : torch::Tensor(), out.features, out.lazy};
  DetectorConfig p = c;
  p.score_threshold = 0, p.nms_pre = settings.pre, p.nms_iou = settings.nms_iou, p.nms_post = settings.post;
  return decode_detections(p, anchors, detached, batch_index);
}

}  // namespace voxeld
