#include "eval/kitti_eval.h"

#include <strings.h>
#include <algorithm>
#include <cmath>
#include <exception>
#include <filesystem>
#include <functional>
#include <map>
#include <numeric>
#include <random>
#include <set>
#include <utility>

#include <Eigen/Core>

#include "common/error.h"
#include "geometry/iou.h"

namespace fs = std::filesystem;

namespace voxeld::eval {

const char* difficulty_name(Difficulty d) {
  switch (d) {
    case Difficulty::Easy: return "easy";
    case Difficulty::Moderate: return "moderate";
    case Difficulty::Hard: return "hard";
  }
  return "?";
}

const char* metric_name(Metric m) {
  switch (m) {
    case Metric::Bbox: return "bbox";
    case Metric::Bev: return "bev";
    case Metric::ThreeD: return "3d";
    case Metric::Aos: return "aos";
  }
  return "?";
}

namespace {

// The devkit's difficulty filters (index: easy, moderate, hard).
constexpr double kMinHeight[3] = {40, 25, 25};  // px; a ground truth with height <= this is ignored
constexpr int kMaxOcclusion[3] = {0, 1, 2};
constexpr double kMaxTruncation[3] = {0.15, 0.30, 0.50};
constexpr double kNoDetection = -10000000;

double threshold_for(const std::string& name, bool lenient, int metric) {
  const bool car = name == "Car";
  if (lenient && metric > 0) return car ? 0.5 : 0.25;
  return car ? 0.7 : 0.5;
}

OverlapSet make_set(const std::string& set_name, const std::vector<std::string>& classes, bool lenient) {
  OverlapSet set{set_name, {}};
  for (const std::string& c : classes) {
    if (c != "Car" && c != "Pedestrian" && c != "Cyclist") {
      throw invalid_input("cannot evaluate class '" + c + "' (KITTI evaluates Car, Pedestrian, Cyclist)");
    }
    set.classes.push_back(
        {c, {threshold_for(c, lenient, 0), threshold_for(c, lenient, 1), threshold_for(c, lenient, 2)}});
  }
  return set;
}

bool same_class(const std::string& a, const std::string& b) {
  return strcasecmp(a.c_str(), b.c_str()) == 0;
}

// The devkit's neighbouring classes: matched detections on them are neither TP nor FP.
bool is_neighbour(const std::string& eval_class, const std::string& gt_type) {
  return (same_class(eval_class, "Car") && same_class(gt_type, "Van")) ||
         (same_class(eval_class, "Pedestrian") && same_class(gt_type, "Person_sitting"));
}

// 2D overlap; criterion -1 = IoU, 0 = intersection over the first box's area (the devkit's DontCare test).
double image_overlap(const Box2D& a, const Box2D& b, int criterion) {
  const double iw = std::min(a.x2, b.x2) - std::max(a.x1, b.x1);
  const double ih = std::min(a.y2, b.y2) - std::max(a.y1, b.y1);
  if (iw <= 0 || ih <= 0) return 0.0;
  const double inter = iw * ih;
  const double area_a = (a.x2 - a.x1) * (a.y2 - a.y1), area_b = (b.x2 - b.x1) * (b.y2 - b.y1);
  return criterion == -1 ? inter / (area_a + area_b - inter) : inter / area_a;
}

// Ground-plane footprint of a camera-frame box: (x, z), (l, w), rotated as the devkit's toPolygon.
double ground_intersection(const CameraBox& a, const CameraBox& b) {
  if (!(a.l > 0 && a.w > 0 && b.l > 0 && b.w > 0)) return 0.0;
  return rotated_intersection_area({a.x, a.z, a.l, a.w, -a.ry}, {b.x, b.z, b.l, b.w, -b.ry});
}

double ground_overlap(const CameraBox& d, const CameraBox& g) {
  const double inter = ground_intersection(d, g);
  if (inter <= 0) return 0.0;
  return inter / (d.l * d.w + g.l * g.w - inter);
}

double box3d_overlap(const CameraBox& d, const CameraBox& g) {
  const double inter_area = ground_intersection(d, g);
  if (inter_area <= 0) return 0.0;
  // Camera y points down: a box spans [y - h, y].
  const double ymax = std::min(d.y, g.y), ymin = std::max(d.y - d.h, g.y - g.h);
  const double inter = inter_area * std::max(0.0, ymax - ymin);
  return inter / (d.h * d.l * d.w + g.h * g.l * g.w - inter);
}

// Everything about one frame that does not depend on the class or difficulty being evaluated.
struct FrameCache {
  const EvalFrame* frame;
  std::array<Eigen::MatrixXd, 3> overlap;  // [metric] (det, gt)
  std::vector<int> dontcare;               // indices of DontCare ground truth
  Eigen::MatrixXd dontcare_overlap;        // (det, dontcare): intersection / detection area, 2D
};

FrameCache build_cache(const EvalFrame& f) {
  FrameCache c;
  c.frame = &f;
  const auto nd = static_cast<Eigen::Index>(f.det.size()), ng = static_cast<Eigen::Index>(f.gt.size());
  for (auto& m : c.overlap) m = Eigen::MatrixXd::Zero(nd, ng);
  for (Eigen::Index g = 0; g < ng; ++g) {
    const KittiObject& gt = f.gt[static_cast<size_t>(g)];
    if (gt.is_dontcare()) {
      c.dontcare.push_back(static_cast<int>(g));
      continue;
    }
    for (Eigen::Index d = 0; d < nd; ++d) {
      const KittiObject& det = f.det[static_cast<size_t>(d)];
      c.overlap[0](d, g) = image_overlap(det.bbox, gt.bbox, -1);
      c.overlap[1](d, g) = ground_overlap(det.box, gt.box);
      c.overlap[2](d, g) = box3d_overlap(det.box, gt.box);
    }
  }
  c.dontcare_overlap = Eigen::MatrixXd::Zero(nd, static_cast<Eigen::Index>(c.dontcare.size()));
  for (Eigen::Index d = 0; d < nd; ++d)
    for (size_t k = 0; k < c.dontcare.size(); ++k)
      c.dontcare_overlap(d, static_cast<Eigen::Index>(k)) =
          image_overlap(f.det[static_cast<size_t>(d)].bbox, f.gt[static_cast<size_t>(c.dontcare[k])].bbox, 0);
  return c;
}

// The devkit's cleanData: 0 = counts, 1 = ignored (neighbour class or outside the difficulty), -1 = other class.
struct ClassView {
  std::vector<int> ignored_gt, ignored_det;
  int n_gt = 0;
  // Some ground truth or detection counts (0 above): a frame without one adds nothing to any statistic.
  bool counts = false;
};

ClassView clean_data(const EvalFrame& f, const std::string& cls, int difficulty) {
  ClassView v;
  for (const KittiObject& g : f.gt) {
    int valid_class = -1;
    if (same_class(g.type, cls))
      valid_class = 1;
    else if (is_neighbour(cls, g.type))
      valid_class = 0;
    const double height = g.bbox.y2 - g.bbox.y1;
    const bool ignore = g.occluded > kMaxOcclusion[difficulty] || g.truncated > kMaxTruncation[difficulty] ||
                        height <= kMinHeight[difficulty];
    if (valid_class == 1 && !ignore) {
      v.ignored_gt.push_back(0);
      ++v.n_gt;
    } else if (valid_class == 0 || (ignore && valid_class == 1)) {
      v.ignored_gt.push_back(1);
    } else {
      v.ignored_gt.push_back(-1);
    }
  }
  for (const KittiObject& d : f.det) {
    const bool valid_class = same_class(d.type, cls);
    if (std::abs(d.bbox.y1 - d.bbox.y2) < kMinHeight[difficulty])
      v.ignored_det.push_back(1);
    else if (valid_class)
      v.ignored_det.push_back(0);
    else
      v.ignored_det.push_back(-1);
  }
  v.counts = v.n_gt > 0 || std::find(v.ignored_det.begin(), v.ignored_det.end(), 0) != v.ignored_det.end();
  return v;
}

struct Stats {
  int tp = 0, fp = 0, fn = 0;
  double similarity = 0;  // -1: neither TP nor FP in this frame
};

// compute_statistics' working memory, one a thread: it runs millions of times on the val split.
struct Scratch {
  std::vector<double> delta;
  std::vector<char> assigned, below_threshold;
};

// The devkit's computeStatistics, over precomputed overlaps; the scores of true positives go to tp_scores
// where given.
Stats compute_statistics(const FrameCache& c, const ClassView& v, int metric, double min_overlap, bool compute_fp,
                         bool compute_aos, double thresh, std::vector<double>* tp_scores = nullptr) {
  const EvalFrame& f = *c.frame;
  const Eigen::MatrixXd& overlap = c.overlap[static_cast<size_t>(metric)];
  const size_t nd = f.det.size();
  Stats s;
  thread_local Scratch scratch;
  std::vector<double>& delta = scratch.delta;
  std::vector<char>& assigned = scratch.assigned;
  std::vector<char>& below_threshold = scratch.below_threshold;
  delta.clear();
  assigned.assign(nd, 0);
  below_threshold.assign(nd, 0);
  if (compute_fp)
    for (size_t j = 0; j < nd; ++j) below_threshold[j] = *f.det[j].score < thresh;

  for (size_t i = 0; i < f.gt.size(); ++i) {
    if (v.ignored_gt[i] == -1) continue;
    int det_idx = -1;
    double valid_detection = kNoDetection, max_iou = 0;
    bool assigned_ignored_det = false;
    for (size_t j = 0; j < nd; ++j) {
      if (v.ignored_det[j] == -1 || assigned[j] || below_threshold[j]) continue;
      const double o = overlap(static_cast<Eigen::Index>(j), static_cast<Eigen::Index>(i));
      const double score = *f.det[j].score;
      if (!compute_fp && o > min_overlap && score > valid_detection) {
        det_idx = static_cast<int>(j);
        valid_detection = score;
      } else if (compute_fp && o > min_overlap && (o > max_iou || assigned_ignored_det) && v.ignored_det[j] == 0) {
        max_iou = o;
        det_idx = static_cast<int>(j);
        valid_detection = 1;
        assigned_ignored_det = false;
      } else if (compute_fp && o > min_overlap && valid_detection == kNoDetection && v.ignored_det[j] == 1) {
        det_idx = static_cast<int>(j);
        valid_detection = 1;
        assigned_ignored_det = true;
      }
    }
    if (valid_detection == kNoDetection && v.ignored_gt[i] == 0) {
      ++s.fn;
    } else if (valid_detection != kNoDetection &&
               (v.ignored_gt[i] == 1 || v.ignored_det[static_cast<size_t>(det_idx)] == 1)) {
      assigned[static_cast<size_t>(det_idx)] = 1;
    } else if (valid_detection != kNoDetection) {
      ++s.tp;
      if (tp_scores) tp_scores->push_back(*f.det[static_cast<size_t>(det_idx)].score);
      if (compute_aos) delta.push_back(f.gt[i].alpha - f.det[static_cast<size_t>(det_idx)].alpha);
      assigned[static_cast<size_t>(det_idx)] = 1;
    }
  }

  if (compute_fp) {
    for (size_t j = 0; j < nd; ++j) {
      if (!(assigned[j] || v.ignored_det[j] == -1 || v.ignored_det[j] == 1 || below_threshold[j])) ++s.fp;
    }
    // Detections on DontCare regions are not false positives. As in the devkit, the test goes through the
    // metric's own overlap function, and DontCare regions have only a 2D box: only the 2D metric suppresses.
    int nstuff = 0;
    if (metric == 0) {
      for (size_t k = 0; k < c.dontcare.size(); ++k) {
        for (size_t j = 0; j < nd; ++j) {
          if (assigned[j] || v.ignored_det[j] == -1 || v.ignored_det[j] == 1 || below_threshold[j]) continue;
          if (c.dontcare_overlap(static_cast<Eigen::Index>(j), static_cast<Eigen::Index>(k)) > min_overlap) {
            assigned[j] = 1;
            ++nstuff;
          }
        }
      }
    }
    s.fp -= nstuff;
    if (compute_aos) {
      if (s.tp > 0 || s.fp > 0) {
        for (double d : delta) s.similarity += (1.0 + std::cos(d)) / 2.0;
      } else {
        s.similarity = -1;
      }
    }
  }
  return s;
}

// AP40 (points 1..40) and AP11 (points 0, 4, ..., 40) of a curve's interpolated precision.
void set_average_precision(Curve& c) {
  double sum40 = 0, sum11 = 0;
  for (int k = 1; k < kRecallPoints; ++k) sum40 += c.precision[static_cast<size_t>(k)];
  for (int k = 0; k < kRecallPoints; k += 4) sum11 += c.precision[static_cast<size_t>(k)];
  c.ap40 = sum40 / 40.0 * 100.0;
  c.ap11 = sum11 / 11.0 * 100.0;
}

// The devkit's getThresholds: scores at which recall is closest to 0, 1/40, 2/40, ...
std::vector<double> get_thresholds(std::vector<double> v, int n_gt) {
  std::sort(v.begin(), v.end(), std::greater<double>());
  std::vector<double> t;
  double current_recall = 0;
  for (size_t i = 0; i < v.size(); ++i) {
    const double l_recall = static_cast<double>(i + 1) / n_gt;
    const double r_recall = i + 1 < v.size() ? static_cast<double>(i + 2) / n_gt : l_recall;
    if ((r_recall - current_recall) < (current_recall - l_recall) && i + 1 < v.size()) continue;
    t.push_back(v[i]);
    current_recall += 1.0 / (kRecallPoints - 1.0);
  }
  return t;
}

struct ClassCurves {
  Curve precision;
  Curve aos;
  int n_gt = 0;
};

// One curve, on the calling thread (evaluate runs the curves in parallel).
// `order`: the frames scored, by index, a frame as often as it is listed (a bootstrap sample); all once when empty.
ClassCurves eval_class(const std::vector<FrameCache>& caches, const std::vector<ClassView>& views, int metric,
                       double min_overlap, bool compute_aos, const std::vector<size_t>& order = {}) {
  std::vector<size_t> all;
  if (order.empty()) {
    all.resize(caches.size());
    for (size_t i = 0; i < all.size(); ++i) all[i] = i;
  }
  const std::vector<size_t>& frames = order.empty() ? all : order;
  const auto n_frames = static_cast<long>(frames.size());
  ClassCurves out;
  // A frame's detection scores do not depend on how often it is drawn: computed once a distinct frame.
  std::vector<std::vector<double>> frame_scores(caches.size());
  std::vector<char> scored(caches.size(), 0);
  for (size_t k : frames) {
    if (scored[k] || !views[k].counts) continue;
    scored[k] = 1;
    compute_statistics(caches[k], views[k], metric, min_overlap, false, false, 0, &frame_scores[k]);
  }
  std::vector<double> v;
  for (size_t k : frames) {
    out.n_gt += views[k].n_gt;
    v.insert(v.end(), frame_scores[k].begin(), frame_scores[k].end());
  }
  const std::vector<double> thresholds = get_thresholds(v, out.n_gt);
  const size_t nt = thresholds.size();

  // Per frame and threshold, summed in frame order afterwards so the result does not depend on the thread count.
  // A frame's statistics depend on the threshold only through which of its detections that take part
  // (ignored_det != -1) reach it; the thresholds descend, so each new count is one new computation.
  // Per distinct frame: its statistics at each threshold (a frame drawn twice counts twice below).
  std::vector<Stats> per(caches.size() * nt);
  std::vector<char> done(caches.size(), 0);
  for (long i = 0; i < n_frames; ++i) {
    const size_t k = frames[static_cast<size_t>(i)];
    if (!views[k].counts || done[k]) continue;
    done[k] = 1;
    std::vector<double> taking_part;
    for (size_t j = 0; j < views[k].ignored_det.size(); ++j)
      if (views[k].ignored_det[j] != -1) taking_part.push_back(*caches[k].frame->det[j].score);
    long last_count = -1;
    Stats last;
    for (size_t t = 0; t < nt; ++t) {
      const long count =
          std::count_if(taking_part.begin(), taking_part.end(), [&](double score) { return !(score < thresholds[t]); });
      if (count != last_count) {
        last = compute_statistics(caches[k], views[k], metric, min_overlap, true, compute_aos, thresholds[t]);
        last_count = count;
      }
      per[k * nt + t] = last;
    }
  }
  std::vector<double> tp(nt, 0), fp(nt, 0), fn(nt, 0), similarity(nt, 0);
  for (size_t i : frames) {
    if (!views[i].counts) continue;
    for (size_t t = 0; t < nt; ++t) {
      const Stats& s = per[i * nt + t];
      tp[t] += s.tp;
      fp[t] += s.fp;
      fn[t] += s.fn;
      if (s.similarity != -1) similarity[t] += s.similarity;
    }
  }
  for (size_t t = 0; t < nt; ++t) {
    if (fp[t] <= static_cast<double>(frames.size()) && tp[t] + fn[t] > 0)
      out.precision.recall_at_one_false_a_frame =
          std::max(out.precision.recall_at_one_false_a_frame, 100.0 * tp[t] / (tp[t] + fn[t]));
  }
  auto& precision = out.precision.precision;
  auto& aos = out.aos.precision;
  for (size_t t = 0; t < nt; ++t) {
    precision[t] = tp[t] / (tp[t] + fp[t]);
    if (compute_aos) aos[t] = similarity[t] / (tp[t] + fp[t]);
  }
  for (size_t t = 0; t < nt; ++t) {
    precision[t] = *std::max_element(precision.begin() + static_cast<long>(t), precision.end());
    if (compute_aos) aos[t] = *std::max_element(aos.begin() + static_cast<long>(t), aos.end());
  }
  for (Curve* c : {&out.precision, &out.aos}) set_average_precision(*c);
  return out;
}

}  // namespace

OverlapSet OverlapSet::strict(const std::vector<std::string>& classes) {
  return make_set("strict", classes, false);
}
OverlapSet OverlapSet::lenient(const std::vector<std::string>& classes) {
  return make_set("lenient", classes, true);
}

Curve ap_ceiling(int n_gt) {
  Curve c;
  if (n_gt <= 0) return c;
  // n_gt true positives and no false one: precision 1 at every threshold the devkit samples.
  const size_t sampled = get_thresholds(std::vector<double>(static_cast<size_t>(n_gt), 1.0), n_gt).size();
  for (size_t t = 0; t < sampled && t < c.precision.size(); ++t) c.precision[t] = 1.0;
  set_average_precision(c);
  return c;
}

EvalResult evaluate(const std::vector<EvalFrame>& frames, const OverlapSet& overlaps) {
  return std::move(evaluate(frames, std::vector<OverlapSet>{overlaps}).front());
}

void BootstrapOptions::validate() const {
  if (samples < 0 || samples > 100000) throw invalid_input("bootstrap: samples must be in 0 .. 100000");
  if (!(level > 0 && level < 1)) throw invalid_input("bootstrap: the interval's level must be in (0, 1)");
}

ApInterval percentile_interval(std::vector<double> values, double level) {
  if (values.empty()) return {};
  std::sort(values.begin(), values.end());
  const auto at = [&](double q) {
    const double h = q * static_cast<double>(values.size() - 1);
    const size_t lo = static_cast<size_t>(std::floor(h));
    const size_t hi = std::min(lo + 1, values.size() - 1);
    return values[lo] + (h - static_cast<double>(lo)) * (values[hi] - values[lo]);
  };
  return {at((1 - level) / 2), at((1 + level) / 2)};
}

std::vector<size_t> bootstrap_sample(size_t n, uint64_t seed, int b) {
  std::mt19937_64 rng(seed + static_cast<uint64_t>(b));
  std::uniform_int_distribution<size_t> pick(0, n == 0 ? 0 : n - 1);
  std::vector<size_t> out(n);
  for (size_t& i : out) i = pick(rng);
  return out;
}

std::vector<EvalResult> evaluate(const std::vector<EvalFrame>& frames, const std::vector<OverlapSet>& sets,
                                 const BootstrapOptions& bootstrap) {
  bootstrap.validate();
  for (const EvalFrame& f : frames) {
    for (const KittiObject& d : f.det) {
      if (!d.score) throw invalid_input("frame " + f.id + ": detection of " + d.type + " has no score");
    }
  }
  std::vector<FrameCache> caches(frames.size());
#pragma omp parallel for schedule(dynamic, 16)
  for (long i = 0; i < static_cast<long>(frames.size()); ++i) {
    caches[static_cast<size_t>(i)] = build_cache(frames[static_cast<size_t>(i)]);
  }

  // The devkit: AOS only if every detection has an orientation (alpha != -10).
  bool compute_aos = true;
  for (const EvalFrame& f : frames)
    for (const KittiObject& d : f.det) compute_aos &= d.alpha != -10;

  // A class's views (cleanData, by difficulty) and the metrics its detections provide do not depend on the
  // overlap set: computed once a class name.
  struct ClassData {
    std::array<bool, 4> evaluated{};
    std::array<std::vector<ClassView>, 3> views;  // by difficulty
  };
  std::map<std::string, ClassData> by_class;
  for (const OverlapSet& overlaps : sets)
    for (const ClassThresholds& cls : overlaps.classes) by_class[cls.name];
  std::vector<std::pair<ClassData*, const std::string*>> class_list;
  for (auto& [name, data] : by_class) {
    // The devkit evaluates a metric of a class only where some detection of that class provides it.
    for (const EvalFrame& f : frames) {
      for (const KittiObject& d : f.det) {
        if (!same_class(d.type, name)) continue;
        data.evaluated[0] = data.evaluated[0] || d.bbox.x1 >= 0;
        data.evaluated[1] = data.evaluated[1] || d.box.x != -1000;
        data.evaluated[2] = data.evaluated[2] || d.box.y != -1000;
      }
    }
    data.evaluated[3] = data.evaluated[0] && compute_aos;
    for (auto& v : data.views) v.resize(frames.size());
    class_list.emplace_back(&data, &name);
  }
  const long view_jobs = static_cast<long>(class_list.size()) * 3;
#pragma omp parallel for schedule(dynamic, 1)
  for (long k = 0; k < view_jobs; ++k) {
    const auto [data, name] = class_list[static_cast<size_t>(k / 3)];
    const int difficulty = static_cast<int>(k % 3);
    for (size_t i = 0; i < frames.size(); ++i)
      data->views[static_cast<size_t>(difficulty)][i] = clean_data(frames[i], *name, difficulty);
  }

  // One curve a (set, class, difficulty, metric), each computed on one thread, all in parallel.
  std::vector<EvalResult> results;
  struct Curves {
    size_t set, cls;
    int difficulty, metric;
    ClassCurves out;
  };
  std::vector<Curves> work;
  for (size_t si = 0; si < sets.size(); ++si) {
    EvalResult result;
    result.overlap_set = sets[si].name;
    result.num_frames = static_cast<int>(frames.size());
    for (size_t ci = 0; ci < sets[si].classes.size(); ++ci) {
      const ClassThresholds& cls = sets[si].classes[ci];
      const ClassData& data = by_class.at(cls.name);
      ClassResult cr;
      cr.thresholds = cls;
      cr.evaluated = data.evaluated;
      for (int difficulty = 0; difficulty < 3; ++difficulty) {
        for (int metric = 0; metric < 3; ++metric)
          if (cr.evaluated[static_cast<size_t>(metric)]) work.push_back({si, ci, difficulty, metric, {}});
        if (!cr.evaluated[0] && !cr.evaluated[1] && !cr.evaluated[2]) {
          int n = 0;
          for (const ClassView& v : data.views[static_cast<size_t>(difficulty)]) n += v.n_gt;
          cr.num_gt[static_cast<size_t>(difficulty)] = n;
        }
      }
      result.classes.push_back(std::move(cr));
    }
    results.push_back(std::move(result));
  }
#pragma omp parallel for schedule(dynamic, 1)
  for (long k = 0; k < static_cast<long>(work.size()); ++k) {
    Curves& w = work[static_cast<size_t>(k)];
    const ClassResult& cr = results[w.set].classes[w.cls];
    const bool aos = w.metric == 0 && cr.evaluated[3];
    w.out = eval_class(caches, by_class.at(cr.thresholds.name).views[static_cast<size_t>(w.difficulty)], w.metric,
                       cr.thresholds.overlap[static_cast<size_t>(w.metric)], aos);
  }
  for (const Curves& w : work) {
    ClassResult& cr = results[w.set].classes[w.cls];
    cr.curves[static_cast<size_t>(w.metric)][static_cast<size_t>(w.difficulty)] = w.out.precision;
    if (w.metric == 0 && cr.evaluated[3]) cr.curves[3][static_cast<size_t>(w.difficulty)] = w.out.aos;
    cr.num_gt[static_cast<size_t>(w.difficulty)] = w.out.n_gt;
  }
  if (bootstrap.samples == 0 || frames.empty()) return results;

  // Every curve again on each sample of the frames; samples in parallel, each one's figures in its own slot, so the
  // intervals do not depend on the thread count.
  const size_t n_work = work.size(), n_samples = static_cast<size_t>(bootstrap.samples);
  std::vector<double> ap40(n_work * n_samples), ap11(n_work * n_samples), aos40(n_work * n_samples),
      aos11(n_work * n_samples);
#pragma omp parallel for schedule(dynamic, 1)
  for (long b = 0; b < static_cast<long>(n_samples); ++b) {
    const std::vector<size_t> sample = bootstrap_sample(frames.size(), bootstrap.seed, static_cast<int>(b));
    for (size_t k = 0; k < n_work; ++k) {
      const Curves& w = work[k];
      const ClassResult& cr = results[w.set].classes[w.cls];
      const bool aos = w.metric == 0 && cr.evaluated[3];
      const ClassCurves c = eval_class(caches, by_class.at(cr.thresholds.name).views[static_cast<size_t>(w.difficulty)],
                                       w.metric, cr.thresholds.overlap[static_cast<size_t>(w.metric)], aos, sample);
      const size_t slot = k * n_samples + static_cast<size_t>(b);
      ap40[slot] = c.precision.ap40;
      ap11[slot] = c.precision.ap11;
      aos40[slot] = c.aos.ap40;
      aos11[slot] = c.aos.ap11;
    }
  }
  const auto interval = [&](const std::vector<double>& all, size_t k) {
    return percentile_interval(std::vector<double>(all.begin() + static_cast<long>(k * n_samples),
                                                   all.begin() + static_cast<long>((k + 1) * n_samples)),
                               bootstrap.level);
  };
  for (size_t k = 0; k < n_work; ++k) {
    const Curves& w = work[k];
    ClassResult& cr = results[w.set].classes[w.cls];
    const size_t m = static_cast<size_t>(w.metric), d = static_cast<size_t>(w.difficulty);
    cr.ap40_interval[m][d] = interval(ap40, k);
    cr.ap11_interval[m][d] = interval(ap11, k);
    if (w.metric == 0 && cr.evaluated[3]) {
      cr.ap40_interval[3][d] = interval(aos40, k);
      cr.ap11_interval[3][d] = interval(aos11, k);
    }
  }
  for (EvalResult& r : results) {
    r.bootstrap_samples = bootstrap.samples;
    r.bootstrap_level = bootstrap.level;
    r.bootstrap_seed = bootstrap.seed;
  }
  return results;
}

PerFrameIou per_frame_car_iou(const std::vector<EvalFrame>& frames) {
  PerFrameIou out;
  constexpr int kModerate = 1;
  double sum = 0;
  for (const EvalFrame& f : frames) {
    const ClassView view = clean_data(f, "Car", kModerate);
    FrameIou fi{f.id, {}, 0};
    for (size_t g = 0; g < f.gt.size(); ++g) {
      if (view.ignored_gt[g] != 0) continue;
      double best = 0;
      for (const KittiObject& d : f.det) {
        if (same_class(d.type, "Car")) best = std::max(best, box3d_overlap(d.box, f.gt[g].box));
      }
      fi.best_iou.push_back(best);
    }
    if (fi.best_iou.empty()) continue;
    fi.mean = std::accumulate(fi.best_iou.begin(), fi.best_iou.end(), 0.0) / static_cast<double>(fi.best_iou.size());
    out.num_cars += static_cast<int>(fi.best_iou.size());
    if (std::all_of(fi.best_iou.begin(), fi.best_iou.end(), [](double x) { return x <= 0; })) {
      out.frames_without_overlap.push_back(f.id);
    }
    sum += fi.mean;
    out.frames.push_back(std::move(fi));
  }
  out.mean_over_frames = out.frames.empty() ? 0.0 : sum / static_cast<double>(out.frames.size());
  out.by_range = car_box_precision_by_range(frames);
  return out;
}

std::vector<CarRangeBand> car_box_precision_by_range(const std::vector<EvalFrame>& frames,
                                                     const std::vector<double>& edges) {
  std::vector<CarRangeBand> bands;
  for (size_t i = 0; i + 1 < edges.size(); ++i) bands.push_back({edges[i], edges[i + 1]});
  constexpr int kModerate = 1;
  constexpr double kReach = 0.7;
  for (const EvalFrame& f : frames) {
    const ClassView view = clean_data(f, "Car", kModerate);
    for (size_t g = 0; g < f.gt.size(); ++g) {
      if (view.ignored_gt[g] != 0) continue;
      const CameraBox& gt = f.gt[g].box;
      const double range = std::hypot(gt.x, gt.z);
      const auto band = std::find_if(bands.begin(), bands.end(),
                                     [&](const CarRangeBand& b) { return range >= b.from && range < b.to; });
      if (band == bands.end()) continue;
      double best_3d = 0, best_bev = 0;
      const CameraBox* best = nullptr;
      for (const KittiObject& d : f.det) {
        if (!same_class(d.type, "Car")) continue;
        best_bev = std::max(best_bev, ground_overlap(d.box, gt));
        const double o = box3d_overlap(d.box, gt);
        if (o > best_3d) best_3d = o, best = &d.box;
      }
      ++band->cars;
      band->reach_3d += best_3d >= kReach;
      band->reach_bev += best_bev >= kReach;
      if (best == nullptr) continue;
      ++band->overlapped;
      band->length_error += best->l - gt.l;
      band->abs_length_error += std::abs(best->l - gt.l);
      band->along_ray_error += ((best->x - gt.x) * gt.x + (best->z - gt.z) * gt.z) / range;
    }
  }
  for (CarRangeBand& b : bands)
    if (b.overlapped > 0) {
      b.length_error /= b.overlapped, b.abs_length_error /= b.overlapped, b.along_ray_error /= b.overlapped;
    }
  return bands;
}

namespace {

std::set<std::string> ids_in(const std::string& dir, const char* what) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw not_found(dir + ": no such " + std::string(what) + " directory");
  std::set<std::string> ids;
  for (const auto& entry : fs::directory_iterator(dir, ec)) {
    if (entry.path().extension() == ".txt") ids.insert(entry.path().stem().string());
  }
  return ids;
}

}  // namespace

LoadedEval load_eval_frames(const std::string& gt_dir, const std::string& det_dir,
                            const std::vector<std::string>& frame_ids) {
  return load_eval_frames(std::vector<GroundTruthSet>{{gt_dir, frame_ids}}, det_dir);
}

LoadedEval load_eval_frames(const std::vector<GroundTruthSet>& sets, const std::string& det_dir) {
  if (sets.empty()) throw invalid_input("evaluation needs at least one ground-truth directory");
  std::vector<std::string> result_dir_of;              // a set's result directory
  std::map<std::string, std::vector<size_t>> readers;  // result directory -> the sets scored from it
  std::vector<std::set<std::string>> gt_ids;
  for (size_t k = 0; k < sets.size(); ++k) {
    result_dir_of.push_back(sets[k].det_dir.empty() ? det_dir : sets[k].det_dir);
    if (result_dir_of.back().empty()) throw invalid_input(sets[k].gt_dir + ": no result directory to score it against");
    readers[result_dir_of.back()].push_back(k);
    gt_ids.push_back(ids_in(sets[k].gt_dir, "ground-truth"));
  }
  std::map<std::string, std::set<std::string>> det_ids;
  for (const auto& [dir, ks] : readers) {
    det_ids[dir] = ids_in(dir, "result");
    for (const std::string& id : det_ids[dir]) {
      bool known = false;
      for (size_t k : ks) known = known || gt_ids[k].count(id) > 0;
      if (!known) {
        std::string dirs;
        for (size_t k : ks) dirs += (dirs.empty() ? "" : ", ") + sets[k].gt_dir;
        throw invalid_input((fs::path(dir) / (id + ".txt")).string() + ": result file for frame " + id +
                            ", which has no ground truth in " + dirs);
      }
    }
  }
  const bool qualify_ids = readers.size() > 1;
  LoadedEval out;
  struct Files {
    std::string gt, det;  // det empty: no result file
  };
  std::vector<Files> files;
  std::map<std::pair<std::string, std::string>, std::string> chosen_from;  // (result dir, frame id) -> label dir
  for (size_t k = 0; k < sets.size(); ++k) {
    const std::string& gt_dir = sets[k].gt_dir;
    const std::string& results = result_dir_of[k];
    std::vector<std::string> ids(sets[k].frame_ids.begin(), sets[k].frame_ids.end());
    if (ids.empty()) ids.assign(gt_ids[k].begin(), gt_ids[k].end());
    for (const std::string& id : ids) {
      if (!gt_ids[k].count(id))
        throw not_found((fs::path(gt_dir) / (id + ".txt")).string() + ": no ground truth for frame " + id);
      const auto [it, fresh] = chosen_from.emplace(std::make_pair(results, id), gt_dir);
      if (!fresh)
        throw invalid_input("frame " + id + " is selected from both " + it->second + " and " + gt_dir +
                            "; one result file cannot score both (give each its own result directory)");
      EvalFrame frame;
      frame.id = qualify_ids ? std::to_string(k + 1) + "/" + id : id;
      files.push_back({(fs::path(gt_dir) / (id + ".txt")).string(), ""});
      if (det_ids.at(results).count(id))
        files.back().det = (fs::path(results) / (id + ".txt")).string();
      else
        out.missing_results.push_back(frame.id);
      out.frames.push_back(std::move(frame));
    }
  }
  // The files are read in parallel; the first error in frame order is the one reported.
  std::vector<std::exception_ptr> errors(files.size());
#pragma omp parallel for schedule(dynamic, 16)
  for (long i = 0; i < static_cast<long>(files.size()); ++i) {
    const auto k = static_cast<size_t>(i);
    try {
      out.frames[k].gt = read_labels(files[k].gt, LabelFile::Labels);
      if (!files[k].det.empty()) out.frames[k].det = read_labels(files[k].det, LabelFile::Results);
    } catch (...) {
      errors[k] = std::current_exception();
    }
  }
  for (const auto& e : errors)
    if (e) std::rethrow_exception(e);
  return out;
}

std::optional<Difficulty> difficulty_of(const KittiObject& object) {
  const double height = object.bbox.y2 - object.bbox.y1;
  for (int d = 0; d < 3; ++d) {
    if (object.occluded <= kMaxOcclusion[d] && object.truncated <= kMaxTruncation[d] && height > kMinHeight[d])
      return static_cast<Difficulty>(d);
  }
  return std::nullopt;
}

}  // namespace voxeld::eval
