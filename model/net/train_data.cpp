#include "net/train_data.h"

#include <filesystem>
#include <numeric>

#include "common/error.h"

namespace fs = std::filesystem;

namespace voxeld::train {

std::vector<std::string> split_ids(const TrainData& d, const KittiIndex& index) {
  const fs::path split = fs::path(d.root) / "ImageSets" / (d.split + ".txt");
  std::vector<std::string> ids = fs::exists(split) ? index.image_set(d.split) : index.frame_ids();
  if (d.max_frames > 0 && static_cast<int>(ids.size()) > d.max_frames) ids.resize(static_cast<size_t>(d.max_frames));
  return ids;
}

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

sim::ObjectBank load_object_bank(const std::vector<TrainData>& trees, const DetectorConfig& config) {
  std::vector<std::string> types;
  for (const AnchorClass& k : config.classes) types.push_back(k.name);
  sim::ObjectBank all;
  for (const TrainData& d : trees) {
    sim::ObjectBank part = sim::build_object_bank(d.root, d.split, types, config.aug_gt_min_points);
    for (auto& object : part.objects) all.objects.push_back(std::move(object));
  }
  return all;
}

void fit_grounds(std::vector<Sample>& samples) {
  // A scene without a plane gets nothing pasted.
#pragma omp parallel for schedule(dynamic, 16)
  for (long i = 0; i < static_cast<long>(samples.size()); ++i) {
    try {
      samples[static_cast<size_t>(i)].ground = sim::GroundEstimate::fit(samples[static_cast<size_t>(i)].points);
    } catch (const Error&) {
    }
  }
}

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

void BatchQueue::push(PreparedBatch b) {
  std::unique_lock<std::mutex> lock(mutex_);
  not_full_.wait(lock, [&] { return queue_.size() < capacity_ || closed_; });
  if (closed_) return;
  queue_.push_back(std::move(b));
  not_empty_.notify_one();
}

PreparedBatch BatchQueue::pop() {
  std::unique_lock<std::mutex> lock(mutex_);
  not_empty_.wait(lock, [&] { return !queue_.empty(); });
  PreparedBatch b = std::move(queue_.front());
  queue_.pop_front();
  not_full_.notify_one();
  return b;
}

void BatchQueue::close() {
  std::lock_guard<std::mutex> lock(mutex_);
  closed_ = true;
  not_full_.notify_all();
}

}  // namespace voxeld::train
