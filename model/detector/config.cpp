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

// The seed's model: VoxelNet at the paper's settings (T = 40 as the seed samples) with the Voxel R-CNN RoI head on
// its dense Conv3D volumes (each level's non-empty voxels: the sites holding points), Voxel R-CNN's RoI settings
// (the defaults of the roi_* keys) and its corner loss. Overrides of kitti_voxelnet.
const char* kKittiVoxelnetRoi = R"(name = kitti_voxelnet_roi
max_points_per_voxel = 40
roi_head = true
roi_query_ranges = 2, 3, 4
roi_loss_weights = 1, 1, 1
)";

// Voxel R-CNN's public reference configuration (car): 0.05 x 0.05 x 0.1 m voxels, the mean of 5 points a voxel,
// the sparse 16-32-64-64 backbone at strides 1, 2, 4, 8 with conv_out to 128 (256-channel BEV), the [5, 5]-layer
// 2D backbone, RoI pooling from the stride 2, 4, 8 levels, Adam one-cycle lr 0.01 for 80 epochs.
const char* kKittiVoxelRcnn = R"(name = kitti_voxel_rcnn
point_range = 0, -40, -3, 70.4, 40, 1
voxel_size = 0.05, 0.05, 0.1
max_points_per_voxel = 5
max_voxels_train = 16000
max_voxels_test = 40000
vfe = mean
middle = sparse
middle_channels = 16, 32, 64, 64
middle_strides = 1, 2, 2, 2
middle_subm = 2
middle_out = 128
rpn_layers = 5, 5
rpn_strides = 1, 2
rpn_filters = 64, 128
rpn_upsample_strides = 1, 2
rpn_upsample_filters = 128, 128
classes = Car
anchor.Car = 3.9, 1.6, 1.56, -1.0
match.Car = 0.6, 0.45
anchor_rotations = 0, 1.5707963267948966
loss = focal
focal = 0.25, 2
direction_classifier = true
loss_weights = 1.0, 1.0, 2.0, 0.2
roi_head = true
roi_levels = 2, 3, 4
roi_query_ranges = 4, 4, 4
roi_grid = 6
roi_max_neighbours = 16
roi_pool = max
roi_mlp = 32
roi_fc = 256, 256
roi_dropout = 0.3
roi_per_frame = 128
roi_fg_fraction = 0.5
roi_fg_iou = 0.55
roi_confidence_iou = 0.25, 0.75
roi_loss_weights = 1, 1, 1
proposals_train = 0.8, 9000, 512
proposals_test = 0.7, 2048, 100
optimizer = adam_onecycle
lr = 0.01
weight_decay = 0.01
epochs = 80
batch_size = 2
grad_clip = 10
aug_object_rotation = 0
aug_object_translation = 0
aug_gt_sampling = 15
aug_gt_min_points = 5
score_threshold = 0.3
nms_iou = 0.1
)";

// The CPU default with the sparse middle layers and a RoI head sized for 2 cores (16-wide point MLPs, 128-wide
// shared layers), pooling all three sparse levels. Overrides of cpu_default.
const char* kCpuDefaultRoi = R"(name = cpu_default_roi
middle = sparse
roi_head = true
roi_mlp = 16
roi_fc = 128, 128
)";

// The CPU default for real scans (issue 26's recipe): cpu_default_roi trained from scratch on a real-heavy mix
// (SynthKITTI, hybrid frames on real scans, real labelled frames, a temporally checked pseudo-labelled raw drive),
// with real objects from a bank and hard negatives mined on real frames pasted along the rays, for 8 epochs
// (model/zoo/cpu_real_roi.md). Overrides of cpu_default_roi.
const char* kCpuRealRoi = R"(name = cpu_real_roi
epochs = 8
aug_bank_objects = 6
aug_negative_objects = 4
)";

// Car, Pedestrian and Cyclist on the CPU default's grid, with the anchors and match thresholds of the field's KITTI
// configs (OpenPCDet's: pedestrians and cyclists positive at BEV IoU 0.5, negative below 0.35). The 2D backbone's
// blocks keep their strides; their upsampling reaches the 0.4 m grid itself (2, 4, 8), so a 0.6 m pedestrian has
// an anchor within 0.2 m of its centre where the car model's 0.8 m head puts it up to 0.4 m away (BEV IoU < 0.35).
// 32 upsampling filters a block: at 0.4 m the three upsampled maps are 128 x 128, and 64 filters put the model over
// its 80 ms budget. Real objects from a bank (--bank) are pasted along the rays, a class drawn first, so the few
// real pedestrians and cyclists are pasted as often as cars. The RoI head refines all three classes
// (class-agnostic, as PV-RCNN's). Six epochs: the three classes share the budget the car model had in four.
// Overrides of cpu_default_roi (model/zoo/cpu_three_class_roi.md).
const char* kCpuThreeClassRoi = R"(name = cpu_three_class_roi
classes = Car, Pedestrian, Cyclist
anchor.Car = 3.9, 1.6, 1.56, -1.0
match.Car = 0.6, 0.45
anchor.Pedestrian = 0.8, 0.6, 1.73, -0.9
match.Pedestrian = 0.5, 0.35
anchor.Cyclist = 1.76, 0.6, 1.73, -0.9
match.Cyclist = 0.5, 0.35
rpn_upsample_strides = 2, 4, 8
rpn_upsample_filters = 32, 32, 32
epochs = 6
aug_bank_objects = 4
)";

struct Builtin {
  const char* name;
  const char* text;
  const char* base;  // text holds overrides of this built-in; null: text is the whole config
};
const Builtin kBuiltins[] = {{"kitti_voxelnet", kKittiVoxelnet, nullptr},
                             {"kitti_voxelnet_roi", kKittiVoxelnetRoi, "kitti_voxelnet"},
                             {"kitti_voxel_rcnn", kKittiVoxelRcnn, nullptr},
                             {"cpu_default", kCpuDefault, nullptr},
                             {"cpu_default_roi", kCpuDefaultRoi, "cpu_default"},
                             {"cpu_real_roi", kCpuRealRoi, "cpu_default_roi"},
                             {"cpu_three_class_roi", kCpuThreeClassRoi, "cpu_default_roi"}};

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
    if (!(std::abs(d) <= 1e9)) throw parse_error(source, line, key, "out of range (at most 1e9 in size)");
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
  std::vector<std::string> names;
  for (const Builtin& b : kBuiltins) names.push_back(b.name);
  return names;
}

int DetectorConfig::bev_stride() const {
  if (middle != MiddleKind::Sparse) return 1;
  int s = 1;
  for (int k : middle_strides) s *= k;
  return s;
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
  return bev_stride() * rpn_strides[0] / rpn_upsample_strides[0];
}

std::array<int, 2> DetectorConfig::feature_map() const {
  const auto g = grid();
  return {g[1] / feature_stride(), g[0] / feature_stride()};
}

uint64_t DetectorConfig::rpn_weight_lower_bound() const {
  // Each block's 3x3 convolutions after its first (whose input width depends on the middle layers), and its
  // upsampling: the weights any network of this config holds at least.
  uint64_t n = 0;
  for (size_t b = 0; b < rpn_layers.size() && b < rpn_filters.size(); ++b) {
    const uint64_t f = static_cast<uint64_t>(std::max(rpn_filters[b], 0));
    n += static_cast<uint64_t>(std::max(rpn_layers[b] - 1, 0)) * f * f * 9;
    if (b < rpn_upsample_filters.size()) n += f * static_cast<uint64_t>(std::max(rpn_upsample_filters[b], 0));
  }
  return n;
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
  // Dense middle layers hold the whole grid; sparse ones only the voxelizer's cell table (4 bytes a cell).
  const double grid_limit = middle == MiddleKind::Sparse ? 1.2e8 : 8e6;
  require(static_cast<double>(g[0]) * g[1] * g[2] <= grid_limit, "voxel_size",
          middle == MiddleKind::Sparse ? "gives a grid over 120M voxels" : "gives a grid over 8M voxels (dense)");
  require(max_points_per_voxel >= 1 && max_points_per_voxel <= 256, "max_points_per_voxel", "must be in [1, 256]");
  require(max_voxels_train >= 100 && max_voxels_test >= 100, "max_voxels_train/max_voxels_test", "must be >= 100");
  require(!vfe_channels.empty() && vfe_channels.size() <= 4, "vfe_channels", "must list 1 to 4 widths");
  for (int c : vfe_channels) require(c >= 2 && c % 2 == 0 && c <= 1024, "vfe_channels", "must be even, in [2, 1024]");
  require(vfe_out >= 1 && vfe_out <= 1024, "vfe_out", "must be in [1, 1024]");
  require(middle != MiddleKind::Conv3d || middle_channels.size() == 3, "middle_channels",
          "must list 3 widths for conv3d");
  for (int c : middle_channels) require(c >= 1 && c <= 1024, "middle_channels", "must be in [1, 1024]");
  if (middle == MiddleKind::Sparse) {
    require(vfe != VfeKind::HandcraftedBev, "middle", "sparse needs voxel features (vfe stacked, single or mean)");
    require(middle_channels.size() >= 2 && middle_channels.size() <= 5, "middle_channels",
            "must list 2 to 5 widths (one a sparse level)");
    require(middle_strides.size() == middle_channels.size(), "middle_strides", "must list one stride a level");
    require(middle_strides[0] == 1, "middle_strides", "must start with 1 (the first level is the voxels)");
    for (int s : middle_strides) require(s == 1 || s == 2, "middle_strides", "must each be 1 or 2");
    require(g[0] % bev_stride() == 0 && g[1] % bev_stride() == 0, "middle_strides",
            "must divide the BEV grid " + std::to_string(g[1]) + " x " + std::to_string(g[0]));
    require(middle_subm >= 1 && middle_subm <= 4, "middle_subm", "must be in [1, 4]");
    require(middle_out >= 0 && middle_out <= 1024, "middle_out", "must be in [0, 1024]");
    int depth = g[2];
    for (size_t k = 1; k < middle_channels.size(); ++k) depth = (depth - 1) / 2 + 1;
    require(middle_out == 0 || depth >= 3, "middle_out", "needs >= 3 height bins at the last sparse level");
  }
  if (roi_head) {
    require(vfe != VfeKind::HandcraftedBev && middle != MiddleKind::None, "roi_head",
            "needs 3D feature volumes to pool from (middle = conv3d or sparse, vfe not bev_handcrafted)");
    const int levels = static_cast<int>(middle == MiddleKind::Sparse ? middle_channels.size() : 3);
    require(!roi_levels.empty() && roi_levels.size() <= static_cast<size_t>(levels), "roi_levels",
            "must list 1 to " + std::to_string(levels) + " levels");
    std::set<int> distinct;
    for (int l : roi_levels) {
      require(l >= 1 && l <= levels, "roi_levels", "must be in [1, " + std::to_string(levels) + "]");
      require(distinct.insert(l).second, "roi_levels", "lists a level twice");
    }
    require(roi_query_ranges.size() == roi_levels.size(), "roi_query_ranges", "must list one range a level");
    for (int q : roi_query_ranges) require(q >= 0 && q <= 8, "roi_query_ranges", "must be in [0, 8]");
    require(roi_grid >= 1 && roi_grid <= 12, "roi_grid", "must be in [1, 12]");
    require(roi_max_neighbours >= 1 && roi_max_neighbours <= 64, "roi_max_neighbours", "must be in [1, 64]");
    require(roi_mlp >= 1 && roi_mlp <= 256, "roi_mlp", "must be in [1, 256]");
    require(!roi_fc.empty() && roi_fc.size() <= 4, "roi_fc", "must list 1 to 4 widths");
    for (int w : roi_fc) require(w >= 1 && w <= 4096, "roi_fc", "must be in [1, 4096]");
    require(roi_dropout >= 0 && roi_dropout < 1, "roi_dropout", "must be in [0, 1)");
    require(roi_per_frame >= 1 && roi_per_frame <= 1024, "roi_per_frame", "must be in [1, 1024]");
    require(roi_fg_fraction >= 0 && roi_fg_fraction <= 1, "roi_fg_fraction", "must be in [0, 1]");
    require(roi_fg_iou > 0 && roi_fg_iou < 1, "roi_fg_iou", "must be in (0, 1)");
    require(roi_confidence_iou[0] >= 0 && roi_confidence_iou[0] < roi_confidence_iou[1] && roi_confidence_iou[1] <= 1,
            "roi_confidence_iou", "must be 0 <= low < high <= 1");
    require(roi_hard_bg_iou >= 0 && roi_hard_bg_iou < roi_fg_iou, "roi_hard_bg_iou", "must be in [0, roi_fg_iou)");
    require(roi_stages >= 1 && roi_stages <= 3, "roi_stages", "must be in [1, 3]");
    require(roi_stage_fg_iou.size() + 1 >= static_cast<size_t>(roi_stages), "roi_stage_fg_iou",
            "must list one threshold for each stage after the first");
    for (double t : roi_stage_fg_iou)
      require(t > roi_hard_bg_iou && t < 1, "roi_stage_fg_iou", "must be in (roi_hard_bg_iou, 1)");
    require(weight_roi_confidence >= 0 && weight_roi_regression >= 0 && weight_roi_corner >= 0, "roi_loss_weights",
            "must be non-negative");
    for (const Proposals* p : {&proposals_train, &proposals_test}) {
      require(p->nms_iou > 0 && p->nms_iou <= 1 && p->pre >= 1 && p->post >= 1 && p->post <= p->pre,
              p == &proposals_train ? "proposals_train" : "proposals_test",
              "must be NMS IoU in (0, 1], pre >= post >= 1");
    }
  }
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
    require(rpn_layers[b] >= 1 && rpn_strides[b] >= 1 && rpn_filters[b] >= 1 && rpn_upsample_strides[b] >= 1 &&
                rpn_upsample_filters[b] >= 1,
            "rpn_*", "must be positive");
    // Bounds past every network trained here: a 5 MB checkpoint once asked for 5 GB of weights before its shapes
    // were compared (the widest RPN of the field, SECOND's, is 256 filters and 6 layers a block).
    require(rpn_layers[b] <= 16, "rpn_layers", "must be in [1, 16]");
    require(rpn_filters[b] <= 1024 && rpn_upsample_filters[b] <= 1024, "rpn_filters/rpn_upsample_filters",
            "must be in [1, 1024]");
    require(rpn_strides[b] <= 8 && rpn_upsample_strides[b] <= 8, "rpn_strides/rpn_upsample_strides",
            "must be in [1, 8]");
    cumulative *= rpn_strides[b];
    require(cumulative % rpn_upsample_strides[b] == 0 &&
                cumulative / rpn_upsample_strides[b] == rpn_strides[0] / rpn_upsample_strides[0],
            "rpn_upsample_strides", "must bring every block to the same resolution");
  }
  for (size_t b = 0, c = static_cast<size_t>(bev_stride()); b < blocks; ++b) {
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
  require(aug_bank_objects >= 0 && aug_bank_objects <= 50, "aug_bank_objects", "must be in [0, 50]");
  require(aug_negative_objects >= 0 && aug_negative_objects <= 50, "aug_negative_objects", "must be in [0, 50]");
  require(aug_far_share >= 0 && aug_far_share <= 1, "aug_far_share", "must be in [0, 1]");
  require(distill_alpha >= 0 && distill_alpha < 1, "distill_alpha", "must be in [0, 1)");
  require(aug_far_max_range > 0 && aug_far_max_range <= 200, "aug_far_max_range", "must be in (0, 200] metres");
  require(aug_far_density_exponent >= 2 && aug_far_density_exponent <= 6, "aug_far_density_exponent",
          "must be in [2, 6] (2: the rays' spreading alone)");
  require(roi_stages == 1 || roi_head, "roi_stages", "a cascade of RoI heads needs roi_head = true");
  require(!roi_point_features || roi_head, "roi_point_features", "needs roi_head = true");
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
      throw parse_error(source, line_no, key, "'" + value + "' is not one of " + text::join(allowed));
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
      c.vfe = static_cast<VfeKind>(choice({"stacked", "single", "bev_handcrafted", "mean"}));
    else if (key == "vfe_channels")
      c.vfe_channels = ints();
    else if (key == "vfe_out")
      c.vfe_out = integer();
    else if (key == "middle")
      c.middle = static_cast<MiddleKind>(choice({"conv3d", "none", "sparse"}));
    else if (key == "middle_channels")
      c.middle_channels = ints();
    else if (key == "middle_strides")
      c.middle_strides = ints();
    else if (key == "middle_subm")
      c.middle_subm = integer();
    else if (key == "middle_out")
      c.middle_out = integer();
    else if (key == "roi_head")
      c.roi_head = parse_bool(value, source, line_no, key);
    else if (key == "roi_levels")
      c.roi_levels = ints();
    else if (key == "roi_query_ranges")
      c.roi_query_ranges = ints();
    else if (key == "roi_grid")
      c.roi_grid = integer();
    else if (key == "roi_max_neighbours")
      c.roi_max_neighbours = integer();
    else if (key == "roi_pool")
      c.roi_max_pool = choice({"avg", "max"}) == 1;
    else if (key == "roi_mlp")
      c.roi_mlp = integer();
    else if (key == "roi_fc")
      c.roi_fc = ints();
    else if (key == "roi_dropout")
      c.roi_dropout = num();
    else if (key == "roi_per_frame")
      c.roi_per_frame = integer();
    else if (key == "roi_fg_fraction")
      c.roi_fg_fraction = num();
    else if (key == "roi_fg_iou")
      c.roi_fg_iou = num();
    else if (key == "roi_confidence_iou") {
      const auto v = fixed(2);
      c.roi_confidence_iou = {v[0], v[1]};
    } else if (key == "roi_hard_bg_iou")
      c.roi_hard_bg_iou = num();
    else if (key == "roi_stages")
      c.roi_stages = integer();
    else if (key == "distill_alpha")
      c.distill_alpha = num();
    else if (key == "roi_point_features")
      c.roi_point_features = parse_bool(value, source, line_no, key);
    else if (key == "roi_stage_fg_iou")
      c.roi_stage_fg_iou = nums();
    else if (key == "roi_loss_weights") {
      const auto v = nums();  // confidence, regression[, corner]: written before the corner loss, two numbers
      if (v.size() != 2 && v.size() != 3) throw parse_error(source, line_no, key, "expected 2 or 3 numbers");
      c.weight_roi_confidence = v[0], c.weight_roi_regression = v[1], c.weight_roi_corner = v.size() == 3 ? v[2] : 0;
    } else if (key == "proposals_train" || key == "proposals_test") {
      const auto v = fixed(3);
      const auto counts = to_ints({v[1], v[2]}, source, line_no, key);
      (key == "proposals_train" ? c.proposals_train : c.proposals_test) = {v[0], counts[0], counts[1]};
    } else if (key == "rpn_layers")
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
    else if (key == "anchor_match")
      c.anchor_match = static_cast<AnchorMatch>(choice({"rotated", "nearest_bev"}));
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
    else if (key == "freeze_batch_norm")
      c.freeze_batch_norm = parse_bool(value, source, line_no, key);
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
    else if (key == "aug_bank_objects")
      c.aug_bank_objects = integer();
    else if (key == "aug_negative_objects")
      c.aug_negative_objects = integer();
    else if (key == "aug_far_share")
      c.aug_far_share = num();
    else if (key == "aug_far_max_range")
      c.aug_far_max_range = num();
    else if (key == "aug_far_density_exponent")
      c.aug_far_density_exponent = num();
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
  std::string names;
  for (const Builtin& b : kBuiltins) {
    if (name_or_path != b.name) {
      names += (names.empty() ? "" : ", ") + std::string(b.name);
      continue;
    }
    if (b.base == nullptr) return parse_config(b.text, b.name);
    std::vector<std::string> overrides;
    for (auto line : text::split_lines(b.text)) {
      const std::string l(line);
      const size_t eq = l.find('=');
      if (eq == std::string::npos) continue;
      const std::string key_part = l.substr(0, eq);
      const auto key = text::split_whitespace(key_part);
      overrides.push_back(std::string(key.at(0)) + "=" + l.substr(l.find_first_not_of(" \t", eq + 1)));
    }
    return with_overrides(load_config(b.base), overrides, b.name);
  }
  std::error_code ec;
  if (!std::filesystem::exists(name_or_path, ec)) {
    throw not_found("config '" + name_or_path + "': neither a built-in (" + names + ") nor a file");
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
  static const char* kVfe[] = {"stacked", "single", "bev_handcrafted", "mean"};
  line("vfe", kVfe[static_cast<int>(c.vfe)]);
  line("vfe_channels", join(as_doubles(c.vfe_channels)));
  line("vfe_out", num(c.vfe_out));
  line("middle", c.middle == MiddleKind::Conv3d ? "conv3d" : c.middle == MiddleKind::None ? "none" : "sparse");
  line("middle_channels", join(as_doubles(c.middle_channels)));
  line("middle_strides", join(as_doubles(c.middle_strides)));
  line("middle_subm", num(c.middle_subm));
  line("middle_out", num(c.middle_out));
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
  line("anchor_match", c.anchor_match == AnchorMatch::Rotated ? "rotated" : "nearest_bev");
  line("loss", c.loss == LossKind::Paper ? "paper" : "focal");
  line("direction_classifier", c.direction_classifier ? "true" : "false");
  line("loss_weights", join({c.weight_positive, c.weight_negative, c.weight_regression, c.weight_direction}));
  line("focal", join({c.focal_alpha, c.focal_gamma}));
  line("roi_head", c.roi_head ? "true" : "false");
  line("roi_levels", join(as_doubles(c.roi_levels)));
  line("roi_query_ranges", join(as_doubles(c.roi_query_ranges)));
  line("roi_grid", num(c.roi_grid));
  line("roi_max_neighbours", num(c.roi_max_neighbours));
  line("roi_pool", c.roi_max_pool ? "max" : "avg");
  line("roi_mlp", num(c.roi_mlp));
  line("roi_fc", join(as_doubles(c.roi_fc)));
  line("roi_dropout", num(c.roi_dropout));
  line("roi_per_frame", num(c.roi_per_frame));
  line("roi_fg_fraction", num(c.roi_fg_fraction));
  line("roi_fg_iou", num(c.roi_fg_iou));
  line("roi_confidence_iou", join(as_doubles(c.roi_confidence_iou)));
  line("roi_hard_bg_iou", num(c.roi_hard_bg_iou));
  line("roi_stages", num(c.roi_stages));
  line("distill_alpha", num(c.distill_alpha));
  line("roi_point_features", c.roi_point_features ? "true" : "false");
  line("roi_stage_fg_iou", join(c.roi_stage_fg_iou));
  line("roi_loss_weights", join({c.weight_roi_confidence, c.weight_roi_regression, c.weight_roi_corner}));
  auto proposals = [&](const DetectorConfig::Proposals& p) {
    return join({p.nms_iou, static_cast<double>(p.pre), static_cast<double>(p.post)});
  };
  line("proposals_train", proposals(c.proposals_train));
  line("proposals_test", proposals(c.proposals_test));
  line("optimizer", c.optimizer == OptimizerKind::Sgd ? "sgd" : "adam_onecycle");
  line("lr", num(c.lr));
  line("lr_decay_epoch", num(c.lr_decay_epoch));
  line("momentum", num(c.momentum));
  line("weight_decay", num(c.weight_decay));
  line("epochs", num(c.epochs));
  line("batch_size", num(c.batch_size));
  line("grad_clip", num(c.grad_clip));
  line("freeze_batch_norm", c.freeze_batch_norm ? "true" : "false");
  line("aug_object_rotation", num(c.aug_object_rotation));
  line("aug_object_translation", num(c.aug_object_translation));
  line("aug_global_scale", join(as_doubles(c.aug_global_scale)));
  line("aug_global_rotation", num(c.aug_global_rotation));
  line("aug_flip", c.aug_flip ? "true" : "false");
  line("aug_gt_sampling", num(c.aug_gt_sampling));
  line("aug_gt_min_points", num(c.aug_gt_min_points));
  line("aug_bank_objects", num(c.aug_bank_objects));
  line("aug_negative_objects", num(c.aug_negative_objects));
  line("aug_far_share", num(c.aug_far_share));
  line("aug_far_max_range", num(c.aug_far_max_range));
  line("aug_far_density_exponent", num(c.aug_far_density_exponent));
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
    if (at == std::string::npos && text.rfind(key + " = ", 0) != 0) {
      // A class's anchor or match for a class the base config lacks (one the overrides add to 'classes'):
      // appended, and parse_config checks the class is listed.
      if (key.rfind("anchor.", 0) == 0 || key.rfind("match.", 0) == 0) {
        text += key + " = " + kv.substr(eq + 1) + "\n";
        continue;
      }
      throw invalid_input(source + ": unknown config key '" + key + "'");
    }
    const size_t start = at == std::string::npos ? 0 : at + 1;
    const size_t end = text.find('\n', start);
    text.replace(start, end - start, key + " = " + kv.substr(eq + 1));
  }
  DetectorConfig out = parse_config(text, source);
  out.validate();
  return out;
}

}  // namespace voxeld
