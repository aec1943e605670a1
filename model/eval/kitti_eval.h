// KITTI object evaluation, scoring exactly as the official devkit (evaluate_object.cpp, 41 recall points):
// 2D box, BEV, 3D and orientation (AOS) curves for easy / moderate / hard, AP40 (mean of points 1..40) and
// AP11 (mean of points 0, 4, ..., 40). Boxes are compared in the camera frame from the label fields, as the
// devkit does. Overlap matrices are computed once a frame and the curves (set, class, difficulty, metric) run in
// parallel.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "kitti/label.h"

namespace voxeld::eval {

constexpr int kRecallPoints = 41;

enum class Difficulty { Easy = 0, Moderate = 1, Hard = 2 };
// Bbox = 2D image box, Bev = ground plane ("detection_ground"), ThreeD = 3D box, Aos = orientation similarity
// over the 2D box matching.
enum class Metric { Bbox = 0, Bev = 1, ThreeD = 2, Aos = 3 };

const char* difficulty_name(Difficulty d);  // easy, moderate, hard
// The easiest difficulty whose filters (2D height, occlusion, truncation) count a ground-truth object; none when
// even hard ignores it.
std::optional<Difficulty> difficulty_of(const KittiObject& object);
const char* metric_name(Metric m);  // bbox, bev, 3d, aos

// The IoU a match needs, per metric (bbox, bev, 3d), for one class.
struct ClassThresholds {
  std::string name;               // KITTI class: Car, Pedestrian, Cyclist
  std::array<double, 3> overlap;  // bbox, bev, 3d
};

// "strict" is KITTI's official set (Car 0.7, Pedestrian 0.5, Cyclist 0.5 for all three metrics); "lenient"
// keeps the 2D thresholds and lowers BEV/3D to Car 0.5, Pedestrian 0.25, Cyclist 0.25 (OpenPCDet's second row).
struct OverlapSet {
  std::string name;
  std::vector<ClassThresholds> classes;
  static OverlapSet strict(const std::vector<std::string>& classes = {"Car", "Pedestrian", "Cyclist"});
  static OverlapSet lenient(const std::vector<std::string>& classes = {"Car", "Pedestrian", "Cyclist"});
};

struct EvalFrame {
  std::string id;
  std::vector<KittiObject> gt;   // label_2 objects, DontCare included
  std::vector<KittiObject> det;  // result objects, each with a score
};

struct Curve {
  std::array<double, kRecallPoints> precision{};  // fraction, at recall 0, 0.025, ..., 1
  double ap11 = 0;                                // percent
  double ap40 = 0;                                // percent
  // Recall (percent) at one false positive a frame: the highest recall of the devkit's sampled thresholds (one per
  // recall point) at which the false positives are at most the frames scored. How many real objects a detector
  // finds at a false alarm a frame, which AP on a few objects hides.
  double recall_at_one_false_a_frame = 0;
};

// A bootstrap interval of an AP: the frames resampled with replacement, the AP of each sample, its percentiles.
struct ApInterval {
  double low = 0, high = 0;  // percent
};

struct ClassResult {
  ClassThresholds thresholds;
  // A class is evaluated only where at least one detection of it exists (the devkit's rule); AOS only when no
  // detection has alpha = -10.
  std::array<bool, 4> evaluated{};               // by Metric
  std::array<std::array<Curve, 3>, 4> curves{};  // [metric][difficulty]
  std::array<int, 3> num_gt{};                   // ground-truth boxes that count, by difficulty
  // With a bootstrap (EvalResult::bootstrap_samples > 0): the interval of each AP, [metric][difficulty].
  std::array<std::array<ApInterval, 3>, 4> ap40_interval{}, ap11_interval{};
};

struct EvalResult {
  std::string overlap_set;
  std::vector<ClassResult> classes;
  int num_frames = 0;
  int bootstrap_samples = 0;  // 0: no intervals
  double bootstrap_level = 0;
  uint64_t bootstrap_seed = 0;
};

// How sure an AP is on the frames at hand: `samples` sets of as many frames, drawn with replacement (sample b's
// frame indices from std::mt19937_64 seeded with seed + b), each scored as the set is; the interval holds the
// central `level` of the sample APs (percentiles by linear interpolation, numpy's default). A difference between
// two models whose intervals overlap is within what the choice of frames alone moves.
struct BootstrapOptions {
  int samples = 0;
  double level = 0.9;
  uint64_t seed = 0;
  void validate() const;  // samples 0 .. 100000, level in (0, 1)
};
// The percentile interval of `values` holding the central `level` (type 7: linear between closest ranks).
ApInterval percentile_interval(std::vector<double> values, double level);
// Sample b's frame indices (n of them, in [0, n)).
std::vector<size_t> bootstrap_sample(size_t n, uint64_t seed, int b);

EvalResult evaluate(const std::vector<EvalFrame>& frames, const OverlapSet& overlaps);
// Several overlap sets over one computation of the frames' overlaps (strict and lenient, as `voxeld eval`).
std::vector<EvalResult> evaluate(const std::vector<EvalFrame>& frames, const std::vector<OverlapSet>& sets,
                                 const BootstrapOptions& bootstrap = {});

// What a perfect detector (every object found, ahead of every false one) scores on n_gt objects of one difficulty
// under the devkit's recall sampling: each true positive is one sampled point until a point is worth less than one
// object, so up to 40 objects AP40 cannot pass (n_gt - 1) / 40 and AP11 its share of points 0, 4, ... under n_gt
// (13 objects: 30.00 and 36.36; 40: 97.5), whatever the detector. An AP over few objects reads against this, not
// against 100.
Curve ap_ceiling(int n_gt);

// Box precision of moderate cars by range, where a far car's box goes wrong: for each moderate ground-truth car, the
// Car detection of highest 3D IoU with it and the one of highest BEV IoU. A band (the label's ground-plane distance
// from the camera, metres) counts its cars, those whose best 3D / BEV IoU reaches 0.7, and over the cars some
// detection overlaps in 3D, the best one's length error (detection minus label: + too long) and its centre's error
// along the ray from the sensor (+ too far), as means.
struct CarRangeBand {
  double from = 0, to = 0;
  int cars = 0, reach_3d = 0, reach_bev = 0, overlapped = 0;
  double length_error = 0, abs_length_error = 0, along_ray_error = 0;  // means over `overlapped`, metres
};
// The seed's per-frame IoU view: for each frame, the best 3D IoU any Car detection reaches with each moderate
// ground-truth car, and their mean.
struct FrameIou {
  std::string id;
  std::vector<double> best_iou;  // one per moderate ground-truth car
  double mean = 0;
};

struct PerFrameIou {
  std::vector<FrameIou> frames;  // frames with at least one moderate car
  double mean_over_frames = 0;
  std::vector<std::string> frames_without_overlap;  // every car's best IoU is 0
  int num_cars = 0;
  std::vector<CarRangeBand> by_range;  // car_box_precision_by_range's bands: 0-30, 30-50, 50-80 m
};

PerFrameIou per_frame_car_iou(const std::vector<EvalFrame>& frames);

std::vector<CarRangeBand> car_box_precision_by_range(const std::vector<EvalFrame>& frames,
                                                     const std::vector<double>& edges = {0, 30, 50, 80});

// Loads ground truth and results by frame id. `frame_ids` empty = every ground-truth frame. Throws for a result
// file whose frame has no ground truth, and for result lines without a score; a ground-truth frame without a
// result file counts as no detections and is listed in `missing_results`.
struct LoadedEval {
  std::vector<EvalFrame> frames;
  std::vector<std::string> missing_results;
};
LoadedEval load_eval_frames(const std::string& gt_dir, const std::string& det_dir,
                            const std::vector<std::string>& frame_ids = {});

// Several label directories (KITTI trees of other drives, say) scored as one set: each with its frame ids (empty =
// all of its frames) and its result directory (empty = `det_dir`, shared). A result file must have ground truth in
// a set reading that directory, and a frame id may be selected once a result directory. KITTI trees each number
// their frames from 000000, so trees whose ids collide are scored with a result directory each; with more than one
// result directory in use, each frame is reported as "K/ID" (K: its set's 1-based position).
struct GroundTruthSet {
  std::string gt_dir;
  std::vector<std::string> frame_ids;
  std::string det_dir = {};
};
LoadedEval load_eval_frames(const std::vector<GroundTruthSet>& sets, const std::string& det_dir);

}  // namespace voxeld::eval
