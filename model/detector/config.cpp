#include "detector/config.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <map>
#include <set>

#include "common/error.h"
#include "common/text.h"

namespace voxeld {

namespace {

// The paper's settings (VoxelNet, car): 0.2 x 0.2 x 0.4 m voxels over [0, 70.4] x [-40, 40] x [-3, 1], T = 35
// (the seed: 40), VFE 7-32-128, three Conv3D, the 4/6/6-layer RPN, SGD lr 0.01.
const char* kKittiVoxelnet = R"(name = kitti_voxelnet
point_range = 0, -40, -3, 70.4, 40, 1
voxel_size = 0.2, 0.2, 0.4
max_points_per_voxel = 35
max_voxels_train = 20000
max_voxels_test = 40000
vfe = stacked
vfe_channels = 32, 128
vfe_out = 128
middle = conv3d
middle_channels = 64, 64, 64
rpn_layers = 4, 6, 6
rpn_strides = 2, 2, 2
rpn_filters = 128, 128, 256
rpn_upsample_strides = 1, 2, 4
rpn_upsample_filters = 256, 256, 256
classes = Car
anchor.Car = 3.9, 1.6, 1.56, -1.0
match.Car = 0.6, 0.45
anchor_rotations = 0, 1.5707963267948966
loss = paper
direction_classifier = false
loss_weights = 1.5, 1.0, 1.0, 0.2
optimizer = sgd
lr = 0.01
lr_decay_epoch = 15
epochs = 30
batch_size = 2
aug_gt_sampling = 0
score_threshold = 0.3
nms_iou = 0.1
)";

// Sized for 2 CPU cores: 0.4 m BEV cells and 0.5 m height bins over the camera's view to 51.2 m, narrow VFE and
// middle layers, a 3/5/5-layer RPN at 64-128 channels with the head at 0.8 m; focal loss and a direction
// classifier, AdamW one-cycle.
const char* kCpuDefault = R"(name = cpu_default
point_range = 0, -25.6, -3, 51.2, 25.6, 1
voxel_size = 0.4, 0.4, 0.5
max_points_per_voxel = 20
max_voxels_train = 16000
max_voxels_test = 24000
vfe = stacked
vfe_channels = 16, 32
vfe_out = 32
middle = conv3d
middle_channels = 16, 16, 16
rpn_layers = 3, 5, 5
rpn_strides = 2, 2, 2
rpn_filters = 64, 64, 128
rpn_upsample_strides = 1, 2, 4
rpn_upsample_filters = 64, 64, 64
classes = Car
anchor.Car = 3.9, 1.6, 1.56, -1.0
match.Car = 0.6, 0.45
anchor_rotations = 0, 1.5707963267948966
loss = focal
direction_classifier = true
loss_weights = 1.5, 1.0, 2.0, 0.2
optimizer = adam_onecycle
lr = 0.003
weight_decay = 0.01
epochs = 4
batch_size = 2
aug_gt_sampling = 6
score_threshold = 0.3
nms_iou = 0.1
)";

std::vector<double> parse_numbers(const std::string& value, const std::string& source, int line,
                                  const std::string& key) {
  std::vector<double> out;
  size_t start = 0;
  while (start <= value.size()) {
    size_t comma = value.find(',', start);
    if (comma == std::string::npos) comma = value.size();
    std::string token = value.substr(start, comma - start);
    const auto tokens = text::split_whitespace(token);
    if (tokens.size() != 1)
      throw parse_error(source, line, key, "expected comma-separated numbers, got '" + value + "'");
    out.push_back(text::parse_double(tokens[0], source, line, key));
    start = comma + 1;
  }
  return out;
}

std::vector<int> to_ints(const std::vector<double>& v, const std::string& source, int line, const std::string& key) {
  std::vector<int> out;
  for (double d : v) {
    if (d != std::floor(d)) throw parse_error(source, line, key, "expected integers");
    out.push_back(static_cast<int>(d));
  }
  return out;
}

bool parse_bool(const std::string& v, const std::string& source, int line, const std::string& key) {
  if (v == "true" || v == "1") return true;
  if (v == "false" || v == "0") return false;
  throw parse_error(source, line, key, "expected true or false, got '" + v + "'");
}

void require(bool ok, const std::string& key, const std::string& what) {
  if (!ok) throw invalid_input("config: " + key + " " + what);
}

std::string join(const std::vector<double>& v) {
  std::string out;
  char buffer[32];
  for (size_t i = 0; i < v.size(); ++i) {
    std::snprintf(buffer, sizeof(buffer), "%.17g", v[i]);
    out += (i ? ", " : "") + std::string(buffer);
  }
  return out;
}

template <typename T>
std::vector<double> as_doubles(const T& v) {
  return std::vector<double>(v.begin(), v.end());
}

}  // namespace

std::vector<std::string> builtin_config_names() {
  return {"kitti_voxelnet", "cpu_default"};
}

std::array<int, 3> DetectorConfig::grid() const {
  std::array<int, 3> g{};
  for (int k = 0; k < 3; ++k) {
    g[static_cast<size_t>(k)] =
        static_cast<int>(std::lround((point_range[static_cast<size_t>(k) + 3] - point_range[static_cast<size_t>(k)]) /
                                     voxel_size[static_cast<size_t>(k)]));
  }
  return g;
}

int DetectorConfig::feature_stride() const {
  return rpn_strides[0] / rpn_upsample_strides[0];
}

std::array<int, 2> DetectorConfig::feature_map() const {
  const auto g = grid();
  return {g[1] / feature_stride(), g[0] / feature_stride()};
}

void DetectorConfig::validate() const {
  for (int k = 0; k < 3; ++k) {
    const size_t i = static_cast<size_t>(k);
    require(point_range[i + 3] > point_range[i], "point_range", "must have max > min on every axis");
    require(voxel_size[i] >= 0.02 && voxel_size[i] <= 10, "voxel_size", "must be in [0.02, 10] m");
    const double cells = (point_range[i + 3] - point_range[i]) / voxel_size[i];
    require(std::abs(cells - std::round(cells)) < 1e-6, "voxel_size", "must divide point_range exactly");
  }
  const auto g = grid();
  require(static_cast<double>(g[0]) * g[1] * g[2] <= 8e6, "voxel_size", "gives a grid over 8M voxels");
  require(max_points_per_voxel >= 1 && max_points_per_voxel <= 256, "max_points_per_voxel", "must be in [1, 256]");
  require(max_voxels_train >= 100 && max_voxels_test >= 100, "max_voxels_train/max_voxels_test", "must be >= 100");
  require(!vfe_channels.empty() && vfe_channels.size() <= 4, "vfe_channels", "must list 1 to 4 widths");
  for (int c : vfe_channels) require(c >= 2 && c % 2 == 0 && c <= 1024, "vfe_channels", "must be even, in [2, 1024]");
  require(vfe_out >= 1 && vfe_out <= 1024, "vfe_out", "must be in [1, 1024]");
  require(middle == MiddleKind::None || middle_channels.size() == 3, "middle_channels", "must list 3 widths");
  if (middle == MiddleKind::Conv3d) {
    // Depth after the three Conv3D layers (stride 2, 1, 2 in z; paddings 1, 0, 1) must stay positive.
    const int d1 = (g[2] + 2 - 3) / 2 + 1, d2 = d1 - 2, d3 = d2 >= 1 ? (d2 + 2 - 3) / 2 + 1 : 0;
    require(d2 >= 1 && d3 >= 1, "voxel_size", "leaves too few height bins for the three Conv3D layers (need >= 4)");
  }
  const size_t blocks = rpn_layers.size();
  require(blocks >= 1 && blocks <= 4, "rpn_layers", "must list 1 to 4 blocks");
  require(rpn_strides.size() == blocks && rpn_filters.size() == blocks && rpn_upsample_strides.size() == blocks &&
              rpn_upsample_filters.size() == blocks,
          "rpn_*", "lists must all have one entry a block");
  int cumulative = 1;
  for (size_t b = 0; b < blocks; ++b) {
    require(rpn_layers[b] >= 1 && rpn_strides[b] >= 1 && rpn_filters[b] >= 1 && rpn_upsample_strides[b] >= 1, "rpn_*",
            "must be positive");
    cumulative *= rpn_strides[b];
    require(cumulative % rpn_upsample_strides[b] == 0 && cumulative / rpn_upsample_strides[b] == feature_stride(),
            "rpn_upsample_strides", "must bring every block to the same resolution");
  }
  for (size_t b = 0, c = 1; b < blocks; ++b) {
    c *= static_cast<size_t>(rpn_strides[b]);
    require(g[0] % static_cast<int>(c) == 0 && g[1] % static_cast<int>(c) == 0, "rpn_strides",
            "must divide the BEV grid " + std::to_string(g[1]) + " x " + std::to_string(g[0]));
  }
  require(!classes.empty(), "classes", "must name at least one class");
  std::set<std::string> names;
  for (const AnchorClass& c : classes) {
    require(c.name == "Car" || c.name == "Pedestrian" || c.name == "Cyclist" || c.name == "Van", "classes",
            "must be among Car, Van, Pedestrian, Cyclist, got '" + c.name + "'");
    require(names.insert(c.name).second, "classes", "lists " + c.name + " twice");
    require(c.length > 0 && c.width > 0 && c.height > 0, "anchor." + c.name, "sizes must be positive");
    require(c.matched > c.unmatched && c.unmatched > 0 && c.matched <= 1, "match." + c.name,
            "must be matched > unmatched > 0, matched <= 1");
  }
  require(!anchor_rotations.empty() && anchor_rotations.size() <= 4, "anchor_rotations", "must list 1 to 4 angles");
  require(weight_positive >= 0 && weight_negative >= 0 && weight_regression >= 0 && weight_direction >= 0,
          "loss_weights", "must be non-negative");
  require(lr > 0 && lr < 1, "lr", "must be in (0, 1)");
  require(epochs >= 1 && epochs <= 1000, "epochs", "must be in [1, 1000]");
  require(batch_size >= 1 && batch_size <= 64, "batch_size", "must be in [1, 64]");
  require(grad_clip > 0, "grad_clip", "must be positive");
  require(aug_global_scale[0] > 0 && aug_global_scale[0] <= aug_global_scale[1], "aug_global_scale",
          "must be 0 < low <= high");
  require(aug_gt_sampling >= 0 && aug_gt_sampling <= 50, "aug_gt_sampling", "must be in [0, 50]");
  require(score_threshold >= 0 && score_threshold < 1, "score_threshold", "must be in [0, 1)");
  require(nms_iou > 0 && nms_iou <= 1, "nms_iou", "must be in (0, 1]");
  require(nms_pre >= 1 && nms_post >= 1, "nms_pre/nms_post", "must be positive");
}

DetectorConfig parse_config(const std::string& content, const std::string& source) {
  DetectorConfig c;
  c.classes.clear();
  std::map<std::string, std::array<double, 4>> anchors;
  std::map<std::string, std::array<double, 2>> matches;
  std::vector<std::string> class_names = {"Car"};
  const auto lines = text::split_lines(content);
  std::set<std::string> seen;
  for (size_t i = 0; i < lines.size(); ++i) {
    const int line_no = static_cast<int>(i) + 1;
    std::string line(lines[i]);
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line = line.substr(0, hash);
    if (text::split_whitespace(line).empty()) continue;
    const size_t eq = line.find('=');
    if (eq == std::string::npos) throw parse_error(source, line_no, "", "expected 'key = value'");
    const std::string key_part = line.substr(0, eq);
    const auto key_tokens = text::split_whitespace(key_part);
    if (key_tokens.size() != 1) throw parse_error(source, line_no, "", "expected one key before '='");
    const std::string key(key_tokens[0]);
    std::string value = line.substr(eq + 1);
    const auto value_tokens = text::split_whitespace(value);
    if (value_tokens.empty()) throw parse_error(source, line_no, key, "no value");
    value = value.substr(value.find_first_not_of(" \t"));
    value = value.substr(0, value.find_last_not_of(" \t") + 1);
    if (!seen.insert(key).second) throw parse_error(source, line_no, key, "set twice");
    auto nums = [&] { return parse_numbers(value, source, line_no, key); };
    auto num = [&] {
      const auto v = nums();
      if (v.size() != 1) throw parse_error(source, line_no, key, "expected one number");
      return v[0];
    };
    auto fixed = [&](size_t n) {
      const auto v = nums();
      if (v.size() != n) throw parse_error(source, line_no, key, "expected " + std::to_string(n) + " numbers");
      return v;
    };
    auto integer = [&] { return to_ints({num()}, source, line_no, key)[0]; };
    auto ints = [&] { return to_ints(nums(), source, line_no, key); };
    auto choice = [&](const std::vector<std::string>& allowed) {
      for (size_t k = 0; k < allowed.size(); ++k)
        if (value == allowed[k]) return static_cast<int>(k);
      std::string list;
      for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
      throw parse_error(source, line_no, key, "'" + value + "' is not one of " + list);
    };
    if (key == "name")
      c.name = value;
    else if (key == "point_range") {
      const auto v = fixed(6);
      std::copy(v.begin(), v.end(), c.point_range.begin());
    } else if (key == "voxel_size") {
      const auto v = fixed(3);
      std::copy(v.begin(), v.end(), c.voxel_size.begin());
    } else if (key == "max_points_per_voxel")
      c.max_points_per_voxel = integer();
    else if (key == "max_voxels_train")
      c.max_voxels_train = integer();
    else if (key == "max_voxels_test")
      c.max_voxels_test = integer();
    else if (key == "crop_to_camera")
      c.crop_to_camera = parse_bool(value, source, line_no, key);
    else if (key == "vfe")
      c.vfe = static_cast<VfeKind>(choice({"stacked", "single", "bev_handcrafted"}));
    else if (key == "vfe_channels")
      c.vfe_channels = ints();
    else if (key == "vfe_out")
      c.vfe_out = integer();
    else if (key == "middle")
      c.middle = static_cast<MiddleKind>(choice({"conv3d", "none", "sparse"}));
    else if (key == "middle_channels")
      c.middle_channels = ints();
    else if (key == "rpn_layers")
      c.rpn_layers = ints();
    else if (key == "rpn_strides")
      c.rpn_strides = ints();
    else if (key == "rpn_filters")
      c.rpn_filters = ints();
    else if (key == "rpn_upsample_strides")
      c.rpn_upsample_strides = ints();
    else if (key == "rpn_upsample_filters")
      c.rpn_upsample_filters = ints();
    else if (key == "classes") {
      class_names.clear();
      for (auto t : text::split_whitespace(value)) {
        std::string name(t);
        if (!name.empty() && name.back() == ',') name.pop_back();
        if (!name.empty()) class_names.push_back(name);
      }
    } else if (key.rfind("anchor.", 0) == 0) {
      const auto v = fixed(4);
      anchors[key.substr(7)] = {v[0], v[1], v[2], v[3]};
    } else if (key.rfind("match.", 0) == 0) {
      const auto v = fixed(2);
      matches[key.substr(6)] = {v[0], v[1]};
    } else if (key == "anchor_rotations")
      c.anchor_rotations = nums();
    else if (key == "loss")
      c.loss = static_cast<LossKind>(choice({"paper", "focal"}));
    else if (key == "direction_classifier")
      c.direction_classifier = parse_bool(value, source, line_no, key);
    else if (key == "loss_weights") {
      const auto v = fixed(4);
      c.weight_positive = v[0], c.weight_negative = v[1], c.weight_regression = v[2], c.weight_direction = v[3];
    } else if (key == "focal") {
      const auto v = fixed(2);
      c.focal_alpha = v[0], c.focal_gamma = v[1];
    } else if (key == "optimizer")
      c.optimizer = static_cast<OptimizerKind>(choice({"sgd", "adam_onecycle"}));
    else if (key == "lr")
      c.lr = num();
    else if (key == "lr_decay_epoch")
      c.lr_decay_epoch = integer();
    else if (key == "momentum")
      c.momentum = num();
    else if (key == "weight_decay")
      c.weight_decay = num();
    else if (key == "epochs")
      c.epochs = integer();
    else if (key == "batch_size")
      c.batch_size = integer();
    else if (key == "grad_clip")
      c.grad_clip = num();
    else if (key == "aug_object_rotation")
      c.aug_object_rotation = num();
    else if (key == "aug_object_translation")
      c.aug_object_translation = num();
    else if (key == "aug_global_scale") {
      const auto v = fixed(2);
      c.aug_global_scale = {v[0], v[1]};
    } else if (key == "aug_global_rotation")
      c.aug_global_rotation = num();
    else if (key == "aug_flip")
      c.aug_flip = parse_bool(value, source, line_no, key);
    else if (key == "aug_gt_sampling")
      c.aug_gt_sampling = integer();
    else if (key == "aug_gt_min_points")
      c.aug_gt_min_points = integer();
    else if (key == "score_threshold")
      c.score_threshold = num();
    else if (key == "nms_iou")
      c.nms_iou = num();
    else if (key == "nms_pre")
      c.nms_pre = integer();
    else if (key == "nms_post")
      c.nms_post = integer();
    else
      throw parse_error(source, line_no, key, "unknown key");
  }
  for (const std::string& name : class_names) {
    AnchorClass a;
    a.name = name;
    if (name == "Pedestrian")
      a.length = 0.8, a.width = 0.6, a.height = 1.73, a.z_centre = -0.6, a.matched = 0.5, a.unmatched = 0.35;
    if (name == "Cyclist")
      a.length = 1.76, a.width = 0.6, a.height = 1.73, a.z_centre = -0.6, a.matched = 0.5, a.unmatched = 0.35;
    if (anchors.count(name)) {
      const auto& v = anchors[name];
      a.length = v[0], a.width = v[1], a.height = v[2], a.z_centre = v[3];
      anchors.erase(name);
    }
    if (matches.count(name)) {
      a.matched = matches[name][0], a.unmatched = matches[name][1];
      matches.erase(name);
    }
    c.classes.push_back(a);
  }
  if (!anchors.empty())
    throw invalid_input(source + ": anchor." + anchors.begin()->first + " for a class not in 'classes'");
  if (!matches.empty())
    throw invalid_input(source + ": match." + matches.begin()->first + " for a class not in 'classes'");
  try {
    c.validate();
  } catch (const Error& e) {
    throw invalid_input(source + ": " + e.what());
  }
  return c;
}

DetectorConfig load_config(const std::string& name_or_path) {
  if (name_or_path == "kitti_voxelnet") return parse_config(kKittiVoxelnet, "kitti_voxelnet");
  if (name_or_path == "cpu_default") return parse_config(kCpuDefault, "cpu_default");
  std::error_code ec;
  if (!std::filesystem::exists(name_or_path, ec)) {
    throw not_found("config '" + name_or_path + "': neither a built-in (kitti_voxelnet, cpu_default) nor a file");
  }
  return parse_config(text::read_file(name_or_path), name_or_path);
}

std::string format_config(const DetectorConfig& c) {
  std::string out;
  auto line = [&](const std::string& key, const std::string& value) { out += key + " = " + value + "\n"; };
  auto num = [&](double v) { return join({v}); };
  line("name", c.name);
  line("point_range", join(as_doubles(c.point_range)));
  line("voxel_size", join(as_doubles(c.voxel_size)));
  line("max_points_per_voxel", num(c.max_points_per_voxel));
  line("max_voxels_train", num(c.max_voxels_train));
  line("max_voxels_test", num(c.max_voxels_test));
  line("crop_to_camera", c.crop_to_camera ? "true" : "false");
  static const char* kVfe[] = {"stacked", "single", "bev_handcrafted"};
  line("vfe", kVfe[static_cast<int>(c.vfe)]);
  line("vfe_channels", join(as_doubles(c.vfe_channels)));
  line("vfe_out", num(c.vfe_out));
  line("middle", c.middle == MiddleKind::Conv3d ? "conv3d" : c.middle == MiddleKind::None ? "none" : "sparse");
  line("middle_channels", join(as_doubles(c.middle_channels)));
  line("rpn_layers", join(as_doubles(c.rpn_layers)));
  line("rpn_strides", join(as_doubles(c.rpn_strides)));
  line("rpn_filters", join(as_doubles(c.rpn_filters)));
  line("rpn_upsample_strides", join(as_doubles(c.rpn_upsample_strides)));
  line("rpn_upsample_filters", join(as_doubles(c.rpn_upsample_filters)));
  std::string names;
  for (const auto& a : c.classes) names += (names.empty() ? "" : ", ") + a.name;
  line("classes", names);
  for (const auto& a : c.classes) {
    line("anchor." + a.name, join({a.length, a.width, a.height, a.z_centre}));
    line("match." + a.name, join({a.matched, a.unmatched}));
  }
  line("anchor_rotations", join(c.anchor_rotations));
  line("loss", c.loss == LossKind::Paper ? "paper" : "focal");
  line("direction_classifier", c.direction_classifier ? "true" : "false");
  line("loss_weights", join({c.weight_positive, c.weight_negative, c.weight_regression, c.weight_direction}));
  line("focal", join({c.focal_alpha, c.focal_gamma}));
  line("optimizer", c.optimizer == OptimizerKind::Sgd ? "sgd" : "adam_onecycle");
  line("lr", num(c.lr));
  line("lr_decay_epoch", num(c.lr_decay_epoch));
  line("momentum", num(c.momentum));
  line("weight_decay", num(c.weight_decay));
  line("epochs", num(c.epochs));
  line("batch_size", num(c.batch_size));
  line("grad_clip", num(c.grad_clip));
  line("aug_object_rotation", num(c.aug_object_rotation));
  line("aug_object_translation", num(c.aug_object_translation));
  line("aug_global_scale", join(as_doubles(c.aug_global_scale)));
  line("aug_global_rotation", num(c.aug_global_rotation));
  line("aug_flip", c.aug_flip ? "true" : "false");
  line("aug_gt_sampling", num(c.aug_gt_sampling));
  line("aug_gt_min_points", num(c.aug_gt_min_points));
  line("score_threshold", num(c.score_threshold));
  line("nms_iou", num(c.nms_iou));
  line("nms_pre", num(c.nms_pre));
  line("nms_post", num(c.nms_post));
  return out;
}

DetectorConfig with_overrides(const DetectorConfig& config, const std::vector<std::string>& key_values,
                              const std::string& source) {
  if (key_values.empty()) return config;
  std::string text = format_config(config);
  for (const std::string& kv : key_values) {
    const size_t eq = kv.find('=');
    if (eq == std::string::npos || eq == 0)
      throw invalid_input(source + ": override needs key=value, got '" + kv + "'");
    const std::string key = kv.substr(0, eq);
    const size_t at = text.find("\n" + key + " = ");
    if (at == std::string::npos && text.rfind(key + " = ", 0) != 0)
      throw invalid_input(source + ": unknown config key '" + key + "'");
    const size_t start = at == std::string::npos ? 0 : at + 1;
    const size_t end = text.find('\n', start);
    text.replace(start, end - start, key + " = " + kv.substr(eq + 1));
  }
  DetectorConfig out = parse_config(text, source);
  out.validate();
  return out;
}

}  // namespace voxeld
