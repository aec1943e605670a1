#include "net/surround.h"

#include <chrono>

namespace voxeld {

namespace {

int network_stride(const DetectorConfig& c) {
  int s = c.bev_stride();
  for (int k : c.rpn_strides) s *= k;
  return s;
}

void add_times(StageTimes& sum, const StageTimes& t) {
  sum.voxelize += t.voxelize, sum.vfe += t.vfe, sum.backbone_3d += t.backbone_3d, sum.backbone_2d += t.backbone_2d;
  sum.dense_head += t.dense_head, sum.roi_head += t.roi_head, sum.postprocess += t.postprocess;
}

}  // namespace

SurroundGeometry SurroundDetector::geometry_for(const DetectorConfig& model, const SurroundOptions& options) {
  return surround_geometry(model, options.margin, network_stride(model));
}

SurroundDetector::SurroundDetector(const Detector& model, const SurroundOptions& options)
    : options_(options),
      geometry_(geometry_for(model.config(), options)),
      sectors_(model.with_point_range(geometry_.sector_range)) {}

std::vector<Detection> SurroundDetector::detect(const PointCloud& scan, StageTimes* times,
                                                const DetectOptions& options) {
  const auto start = std::chrono::steady_clock::now();
  std::vector<PointCloud> clouds;
  for (int k = 0; k < kSurroundSectors; ++k) clouds.push_back(sector_points(scan, k, options_.margin));
  const double split_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  StageTimes sum;
  sum.voxelize = split_ms;
  // A sector without points (a cloud cropped to one camera, say) has nothing to detect and skips the network.
  std::vector<std::vector<Detection>> found(clouds.size());
  std::vector<const PointCloud*> batch;
  std::vector<size_t> sector;
  for (size_t k = 0; k < clouds.size(); ++k)
    if (clouds[k].rows() > 0) batch.push_back(&clouds[k]), sector.push_back(k);
  if (options_.batched && !batch.empty()) {
    StageTimes t;
    std::vector<std::vector<Detection>> out =
        sectors_->detect_batch(batch, std::vector<DetectOptions>(batch.size(), options), &t);
    for (size_t j = 0; j < batch.size(); ++j) found[sector[j]] = std::move(out[j]);
    add_times(sum, t);
  } else {
    for (size_t j = 0; j < batch.size(); ++j) {
      StageTimes t;
      found[sector[j]] = sectors_->detect(*batch[j], &t, options);
      add_times(sum, t);
    }
  }
  const auto merge_start = std::chrono::steady_clock::now();
  const DetectorConfig& c = sectors_->config();
  std::vector<std::vector<ScoredBox>> boxes(found.size());
  for (size_t k = 0; k < found.size(); ++k)
    for (const Detection& d : found[k]) boxes[k].push_back(scored_box_of(d));
  const double nms_iou = options.nms_iou >= 0 ? options.nms_iou : c.nms_iou;
  std::vector<Detection> merged;
  for (const ScoredBox& b : merge_sector_boxes(boxes, options_.tolerance, nms_iou, kSurroundSectors * c.nms_post))
    merged.push_back(detection_of(b, c));
  sum.postprocess += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - merge_start).count();
  if (times != nullptr) *times = sum;
  return merged;
}

}  // namespace voxeld
