#include "kitti/dataset.h"

#include <algorithm>
#include <cctype>
#include <cstdint>
#include <filesystem>
#include <fstream>

#include "common/error.h"
#include "common/text.h"
#include "io/image_header.h"

namespace fs = std::filesystem;

namespace voxeld {

RootSpec parse_root_spec(const std::string& spec, const std::string& default_split) {
  const size_t colon = spec.rfind(':');
  if (colon != std::string::npos && colon > 0 && spec.find('/', colon) == std::string::npos)
    return {spec.substr(0, colon), spec.substr(colon + 1)};
  return {spec, default_split};
}

ImageSize read_png_size(const std::string& path) {
  const ImageSize size = png_size_from_header(text::read_file_head(path, 24), path);
  const uint32_t width = static_cast<uint32_t>(size.width), height = static_cast<uint32_t>(size.height);
  if (width > 1u << 16 || height > 1u << 16) {  // (zero sizes are refused by the header's reader)
    throw parse_error(path, 0, "IHDR",
                      "implausible image size " + std::to_string(width) + "x" + std::to_string(height));
  }
  return {static_cast<int>(width), static_cast<int>(height)};
}

namespace {

std::vector<std::string> scan_ids(const fs::path& velodyne_dir) {
  std::vector<std::string> ids;
  std::error_code ec;
  if (!fs::is_directory(velodyne_dir, ec)) return ids;
  for (const auto& entry : fs::directory_iterator(velodyne_dir, ec)) {
    if (entry.path().extension() == ".bin") ids.push_back(entry.path().stem().string());
  }
  std::sort(ids.begin(), ids.end());
  return ids;
}

std::string existing(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec) ? p.string() : std::string();
}

}  // namespace

KittiIndex KittiIndex::open(const std::string& root) {
  std::error_code ec;
  if (!fs::is_directory(root, ec)) throw not_found(root + ": no such KITTI root directory");
  KittiIndex index;
  index.root_ = root;
  index.training_ids_ = scan_ids(fs::path(root) / "training" / "velodyne");
  index.testing_ids_ = scan_ids(fs::path(root) / "testing" / "velodyne");
  if (index.training_ids_.empty() && index.testing_ids_.empty()) {
    throw not_found(root + ": not a KITTI root (no training/velodyne/*.bin or testing/velodyne/*.bin)");
  }
  return index;
}

std::vector<std::string> KittiIndex::frame_ids(const std::string& split) const {
  if (split == "training") return training_ids_;
  if (split == "testing") return testing_ids_;
  throw invalid_input("unknown split '" + split + "' (expected training or testing)");
}

KittiFramePaths KittiIndex::paths(const std::string& id, const std::string& split) const {
  const auto ids = frame_ids(split);
  if (!std::binary_search(ids.begin(), ids.end(), id)) {
    throw not_found(root_ + ": frame " + id + " not in " + split + "/velodyne");
  }
  const fs::path base = fs::path(root_) / split;
  KittiFramePaths p;
  p.id = id;
  p.velodyne = (base / "velodyne" / (id + ".bin")).string();
  p.calib = existing(base / "calib" / (id + ".txt"));
  p.label = existing(base / "label_2" / (id + ".txt"));
  p.image = existing(base / "image_2" / (id + ".png"));
  return p;
}

KittiFrame KittiIndex::load(const std::string& id, const std::string& split) const {
  const KittiFramePaths p = paths(id, split);
  KittiFrame frame;
  frame.id = id;
  frame.points = read_kitti_bin(p.velodyne);
  if (!p.calib.empty()) frame.calib = read_calibration(p.calib);
  if (!p.label.empty()) frame.labels = read_labels(p.label);
  if (!p.image.empty()) frame.image_size = read_png_size(p.image);
  return frame;
}

std::vector<std::string> KittiIndex::image_set(const std::string& name) const {
  return read_image_set((fs::path(root_) / "ImageSets" / (name + ".txt")).string());
}

std::vector<std::string> KittiIndex::split_frames(const std::string& name) const {
  if (name.empty()) return frame_ids();
  const fs::path file = fs::path(root_) / "ImageSets" / (name + ".txt");
  if (!fs::exists(file)) throw not_found(file.string() + ": no such split");
  return read_image_set(file.string());
}

}  // namespace voxeld
