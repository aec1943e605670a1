// dense_head: the anchor head's convolutions and its boxes decoded (detections, the second stage's proposals).
#include <algorithm>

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

}  // namespace net

std::vector<Detection> net::decode_detections(const DetectorConfig& c, const AnchorSet& anchors, const HeadOutput& out,
                                              int64_t batch_index) {
  const auto scores = torch::sigmoid(out.cls[batch_index]).to(torch::kCPU).contiguous();  // (N,)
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
  const auto reg = out.reg[batch_index].to(torch::kCPU).contiguous();
  const float* r = reg.data_ptr<float>();
  torch::Tensor dir;  // (N,) int64
  if (out.dir.defined()) dir = out.dir[batch_index].argmax(1).to(torch::kCPU).contiguous();
  const int64_t* d = dir.defined() ? dir.data_ptr<int64_t>() : nullptr;
  std::vector<ScoredBox> boxes;
  for (int64_t i : candidates) {
    std::array<float, 7> delta;
    std::copy(r + i * 7, r + i * 7 + 7, delta.begin());
    Box3D box = decode_box(delta, anchors.boxes[static_cast<size_t>(i)]);
    if (d != nullptr) box.heading = resolve_heading(box.heading, static_cast<int>(d[i]));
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
  HeadOutput detached{out.cls.detach(), out.reg.detach(), out.dir.defined() ? out.dir.detach() : torch::Tensor()};
  DetectorConfig p = c;
  p.score_threshold = 0, p.nms_pre = settings.pre, p.nms_iou = settings.nms_iou, p.nms_post = settings.post;
  return decode_detections(p, anchors, detached, batch_index);
}

}  // namespace voxeld
