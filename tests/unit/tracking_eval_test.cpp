// The tracking evaluation against what the official KITTI tracking devkit and TrackEval scored for
// ../shared/kitti_tracking_vectors: every set, class and sequence; counts exactly, fractions within 1e-9.
#include "eval/tracking_eval.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "common/assignment.h"
#include "common/error.h"
#include "common/text.h"
#include "support/test_support.h"

namespace voxeld::eval {
namespace {

using nlohmann::json;

std::string vectors_dir() {
  return testing::shared_dir() + "/kitti_tracking_vectors";
}

#define VOXELD_REQUIRE_TRACKING_VECTORS()                                                      \
  do {                                                                                         \
    if (!std::filesystem::exists(vectors_dir() + "/expected.json"))                            \
      GTEST_SKIP() << "KITTI tracking vectors not found at " << vectors_dir() << "; skipping"; \
  } while (0)

json expected() {
  return json::parse(text::read_file(vectors_dir() + "/expected.json"));
}

std::vector<TrackingSequence> sequences(const std::string& set, const std::vector<std::string>& only = {}) {
  const std::string gt = vectors_dir() + "/gt";
  return read_tracking_sequences(gt + "/label_02", vectors_dir() + "/results/" + set + "/data",
                                 read_seqmap(gt + "/evaluate_tracking.seqmap"), only);
}

// A figure as the vectors write it: a number, or "inf" / "-inf" where the devkit divides by zero.
double as_number(const json& want) {
  if (want.is_string()) return want == "-inf" ? -INFINITY : want == "inf" ? INFINITY : NAN;
  return want.get<double>();
}

void expect_near(const json& want, double got, const std::string& what) {
  ASSERT_TRUE(want.is_number() || want.is_string()) << what << ": " << want;
  const double w = as_number(want);
  ASSERT_FALSE(std::isnan(w)) << what << ": " << want;
  if (std::isinf(w)) {
    EXPECT_EQ(w, got) << what;
    return;
  }
  EXPECT_NEAR(got, w, 1e-9 + 1e-12 * std::abs(w)) << what;
}
void expect_count(const json& want, long got, const std::string& what) {
  ASSERT_TRUE(want.is_number()) << what << ": " << want;
  EXPECT_EQ(got, std::lround(want.get<double>())) << what;
}

void check_devkit(const json& want, const DevkitTrackingResult& r, const std::string& what) {
  if (want.is_null()) {
    EXPECT_FALSE(r.evaluated) << what << " is not evaluated by the devkit";
    return;
  }
  ASSERT_TRUE(r.evaluated) << what << ": " << r.message;
  const json& f = want.contains("full") ? want["full"] : want;
  const std::vector<std::pair<const char*, double>> ratios = {{"MOTA", r.mota},
                                                              {"MOTP", r.motp},
                                                              {"MOTAL", r.motal},
                                                              {"MODA", r.moda},
                                                              {"MODP", r.modp},
                                                              {"recall", r.recall},
                                                              {"precision", r.precision},
                                                              {"F1", r.f1},
                                                              {"FAR", r.far},
                                                              {"MT", r.mt},
                                                              {"PT", r.pt},
                                                              {"ML", r.ml}};
  for (const auto& [key, value] : ratios) expect_near(f[key], value, what + " " + key);
  const std::vector<std::pair<const char*, long>> counts = {{"TP", r.tp},
                                                            {"ignored_TP", r.ignored_tp},
                                                            {"FP", r.fp},
                                                            {"FN", r.fn},
                                                            {"IDS", r.ids},
                                                            {"ignored_FN", r.ignored_fn},
                                                            {"FRAG", r.frag},
                                                            {"gt_trajectories", r.gt_trajectories},
                                                            {"tracker_trajectories", r.tracker_trajectories}};
  for (const auto& [key, value] : counts) expect_count(f[key], value, what + " " + key);
  if (want.contains("full")) {
    expect_count(f["n_gt"], r.n_gt, what + " n_gt");
    expect_count(f["n_gt_ignored"], r.n_gt_ignored, what + " n_gt_ignored");
    expect_count(f["n_tr"], r.n_tr, what + " n_tr");
    expect_count(f["tracker_objects_ignored"], r.tracker_objects_ignored, what + " tracker_objects_ignored");
    expect_count(f["MT_count"], r.mt_count, what + " MT_count");
    expect_count(f["PT_count"], r.pt_count, what + " PT_count");
    expect_count(f["ML_count"], r.ml_count, what + " ML_count");
    expect_count(f["frames_counted"], r.frames_counted, what + " frames_counted");
    expect_count(f["n_gt_trajectories_all_ignored"], r.gt_trajectories_all_ignored, what + " all ignored");
    expect_near(f["total_overlap"], r.total_overlap, what + " total_overlap");
  }
}

// The devkit's printed figures (6 decimals) of one sequence evaluated alone.
void check_devkit_printed(const json& want, const DevkitTrackingResult& r, const std::string& what) {
  if (want.is_null()) {
    EXPECT_FALSE(r.evaluated) << what;
    return;
  }
  ASSERT_TRUE(r.evaluated) << what << ": " << r.message;
  for (const auto& [key, value] : std::vector<std::pair<const char*, double>>{{"MOTA", r.mota},
                                                                              {"MOTP", r.motp},
                                                                              {"MOTAL", r.motal},
                                                                              {"MODA", r.moda},
                                                                              {"MODP", r.modp},
                                                                              {"recall", r.recall},
                                                                              {"precision", r.precision},
                                                                              {"F1", r.f1},
                                                                              {"MT", r.mt},
                                                                              {"PT", r.pt},
                                                                              {"ML", r.ml}})
    if (std::isinf(as_number(want[key])))
      EXPECT_EQ(value, as_number(want[key])) << what << " " << key;
    else
      EXPECT_NEAR(value, as_number(want[key]), 5.1e-7) << what << " " << key;
  for (const auto& [key, value] :
       std::vector<std::pair<const char*, long>>{{"TP", r.tp},
                                                 {"ignored_TP", r.ignored_tp},
                                                 {"FP", r.fp},
                                                 {"FN", r.fn},
                                                 {"IDS", r.ids},
                                                 {"FRAG", r.frag},
                                                 {"ignored_FN", r.ignored_fn},
                                                 {"gt_objects_ignored", r.n_gt_ignored},
                                                 {"tracker_objects_total", r.n_tr},
                                                 {"tracker_objects_ignored", r.tracker_objects_ignored},
                                                 {"tracker_trajectories", r.tracker_trajectories}})
    expect_count(want[key], value, what + " " + key);
  expect_count(want["gt_objects_total"], r.n_gt + r.n_gt_ignored, what + " gt_objects_total");
}

void check_trackeval(const json& f, const TrackEvalResult& r, const std::string& what, bool combined) {
  const std::vector<std::pair<const char*, double>> ratios = {{"HOTA", TrackEvalResult::mean(r.hota)},
                                                              {"DetA", TrackEvalResult::mean(r.det_a)},
                                                              {"AssA", TrackEvalResult::mean(r.ass_a)},
                                                              {"DetRe", TrackEvalResult::mean(r.det_re)},
                                                              {"DetPr", TrackEvalResult::mean(r.det_pr)},
                                                              {"AssRe", TrackEvalResult::mean(r.ass_re)},
                                                              {"AssPr", TrackEvalResult::mean(r.ass_pr)},
                                                              {"LocA", TrackEvalResult::mean(r.loc_a)},
                                                              {"MOTA", r.mota},
                                                              {"MOTP", r.motp},
                                                              {"MODA", r.moda},
                                                              {"CLR_Re", r.clr_re},
                                                              {"CLR_Pr", r.clr_pr},
                                                              {"IDF1", r.idf1},
                                                              {"IDR", r.idr},
                                                              {"IDP", r.idp}};
  for (const auto& [key, value] : ratios) expect_near(f[key], value, what + " " + key);
  const std::vector<std::pair<const char*, long>> counts = {
      {"CLR_TP", r.clr_tp}, {"CLR_FN", r.clr_fn}, {"CLR_FP", r.clr_fp},   {"IDSW", r.idsw}, {"MT", r.mt},
      {"PT", r.pt},         {"ML", r.ml},         {"Frag", r.frag},       {"IDTP", r.idtp}, {"IDFN", r.idfn},
      {"IDFP", r.idfp},     {"Dets", r.dets},     {"GT_Dets", r.gt_dets}, {"IDs", r.ids},   {"GT_IDs", r.gt_ids}};
  for (const auto& [key, value] : counts) expect_count(f[key], value, what + " " + key);
  if (!combined) return;
  const std::vector<std::pair<const char*, double>> more = {{"OWTA", TrackEvalResult::mean(r.owta)},
                                                            {"HOTA(0)", r.hota0},
                                                            {"LocA(0)", r.loc_a0},
                                                            {"HOTALocA(0)", r.hota_loc_a0},
                                                            {"MTR", r.mtr},
                                                            {"PTR", r.ptr},
                                                            {"MLR", r.mlr},
                                                            {"sMOTA", r.smota},
                                                            {"CLR_F1", r.clr_f1},
                                                            {"FP_per_frame", r.fp_per_frame},
                                                            {"MOTAL", r.motal},
                                                            {"MOTP_sum", r.motp_sum}};
  for (const auto& [key, value] : more) expect_near(f[key], value, what + " " + key);
  expect_count(f["CLR_Frames"], r.clr_frames, what + " CLR_Frames");
}

class TrackingConformance : public ::testing::TestWithParam<std::string> {};

TEST_P(TrackingConformance, EveryFigureOfBothToolsForEveryClassAndSequence) {
  VOXELD_REQUIRE_TRACKING_VECTORS();
  const std::string set = GetParam();
  const json want = expected()["sets"][set];
  const std::vector<TrackingSequence> all = sequences(set);
  for (TrackingClass cls : {TrackingClass::Car, TrackingClass::Pedestrian}) {
    const std::string name = tracking_class_name(cls);
    check_devkit(want["kitti_devkit"][name], evaluate_tracking_devkit(all, cls), set + " devkit " + name);
    const TrackEvalResult te = evaluate_tracking_trackeval(all, cls);
    check_trackeval(want["trackeval"][name]["full"], te, set + " trackeval " + name, true);
    const json& per_alpha = want["trackeval"][name]["per_alpha"];
    for (size_t a = 0; a < kHotaAlphas; ++a) {
      const std::string at = set + " " + name + " alpha " + std::to_string(a);
      expect_near(per_alpha["alpha"][a], te.alpha[a], at);
      expect_near(per_alpha["HOTA"][a], te.hota[a], at + " HOTA");
      expect_near(per_alpha["AssA"][a], te.ass_a[a], at + " AssA");
      expect_near(per_alpha["LocA"][a], te.loc_a[a], at + " LocA");
      expect_count(per_alpha["HOTA_TP"][a], std::lround(te.hota_tp[a]), at + " HOTA_TP");
      expect_count(per_alpha["HOTA_FP"][a], std::lround(te.hota_fp[a]), at + " HOTA_FP");
    }
    for (const TrackingSequence& s : all) {
      const std::vector<TrackingSequence> one = {s};
      check_devkit_printed(want["kitti_devkit"]["per_sequence"][s.name][name], evaluate_tracking_devkit(one, cls),
                           set + " devkit " + name + " " + s.name);
      check_trackeval(want["trackeval"][name]["per_sequence"][s.name], evaluate_tracking_trackeval(one, cls),
                      set + " trackeval " + name + " " + s.name, false);
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Sets, TrackingConformance,
                         ::testing::Values("exact", "dropped", "jitter", "idswitch", "false", "relabel", "empty",
                                           "pointrcnn_iou"));

TEST(TrackingEval, TheToolsStopWhereTheyStop) {
  TrackingSequence s;
  s.name = "0000";
  s.last = 3;
  const auto line = [](int frame, int id, const std::string& type) {
    TrackedObject t;
    t.frame = frame;
    t.track_id = id;
    t.object.type = type;
    t.object.bbox = {10, 10, 100, 80};
    return tracking_box(t);
  };
  s.gt = {line(0, 0, "Car"), line(1, 0, "Car")};
  // An id twice in a frame: the devkit skips the class, TrackEval stops.
  s.results = {line(0, 5, "Car"), line(0, 5, "Car")};
  const DevkitTrackingResult d = evaluate_tracking_devkit({s}, TrackingClass::Car);
  EXPECT_FALSE(d.evaluated);
  EXPECT_NE(d.message.find("not unique for sequence 0000: frame 0"), std::string::npos) << d.message;
  EXPECT_THROW(evaluate_tracking_trackeval({s}, TrackingClass::Car), Error);
  // A type TrackEval does not know, and a frame past the sequence's end.
  s.results = {line(0, 5, "Truckk")};
  try {
    evaluate_tracking_trackeval({s}, TrackingClass::Car);
    ADD_FAILURE() << "an unknown type was taken";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("'truckk' is not a KITTI tracking type"), std::string::npos) << e.what();
  }
  s.results = {line(3, 5, "Car")};
  EXPECT_THROW(evaluate_tracking_trackeval({s}, TrackingClass::Car), Error);
  // The devkit takes that frame (it counts last - first + 1 frames) and matches nothing there.
  const DevkitTrackingResult late = evaluate_tracking_devkit({s}, TrackingClass::Car);
  ASSERT_TRUE(late.evaluated) << late.message;
  EXPECT_EQ(late.fp, 1);
  EXPECT_EQ(late.fn, 2);
  EXPECT_EQ(late.frames_counted, 4);
}

TEST(TrackingEval, ResultFilesAreReadWithTheirLineInErrors) {
  // The evaluation's own reader: the fields it converts, and a check of the others.
  EXPECT_THROW(parse_tracking_boxes("0 1 Car 0 0 0 1 2 3 4 1 1 1 0 0 10\n", "r.txt"), Error);
  try {
    parse_tracking_boxes("0 1 Car 0 0 0 1 2 3 4 1 1 1 0 0 10 0\n0 2 Car 0 0 0 1 2 3 4 1 1 1 0 zero 10 0\n", "r.txt");
    ADD_FAILURE() << "a field that is no number was taken";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("r.txt:2: field y"), std::string::npos) << e.what();
  }
  const std::vector<TrackingBox> boxes =
      parse_tracking_boxes("3 7 Person_sitting 1.0 2 0.5 1 2 3 4 1 1 1 0 0 10 0.1 0.9\r\n\n", "r.txt");
  ASSERT_EQ(boxes.size(), 1u);
  EXPECT_EQ(boxes[0].type, "person_sitting");
  EXPECT_EQ(boxes[0].truncation, 1);
  EXPECT_EQ(boxes[0].occlusion, 2);
  EXPECT_EQ(boxes[0].box.x2, 3.0);
  try {  // a converted field
    parse_tracking_boxes("0 1 Car 0 0 0 1 2 3 4 1 1 1 0 0 10 0\n0 2 Car 0 0 0 1 2 x 4 1 1 1 0 0 10 0 0.5\n", "r.txt");
    ADD_FAILURE() << "a bad number was taken";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("r.txt:2: field x2"), std::string::npos) << e.what();
  }
  // What voxeld track writes reads back as the tools read it.
  TrackedObject written;
  written.frame = 7;
  written.track_id = 3;
  written.object.type = "Pedestrian";
  written.object.bbox = {1, 2, 3, 4};
  written.object.score = 0.9;
  const std::string line = format_tracking_results({written});
  EXPECT_NE(line.find(" 0.9000\n"), std::string::npos) << line;
  const std::vector<TrackingBox> back = parse_tracking_boxes(line, "again");
  ASSERT_EQ(back.size(), 1u);
  EXPECT_EQ(back[0].frame, 7);
  EXPECT_EQ(back[0].track_id, 3);
  EXPECT_EQ(back[0].type, "pedestrian");
  EXPECT_EQ(back[0].box.x2, 3.0);
}

TEST(Assignment, FindsTheLeastSumOnRectangularMatrices) {
  // 3 x 2: the best pair of rows for the two columns.
  const auto pairs = min_cost_assignment({{4, 1}, {2, 0}, {3, 2}});
  ASSERT_EQ(pairs.size(), 2u);
  double sum = 0;
  const std::vector<std::vector<double>> c = {{4, 1}, {2, 0}, {3, 2}};
  for (const auto& [i, j] : pairs) sum += c[static_cast<size_t>(i)][static_cast<size_t>(j)];
  EXPECT_DOUBLE_EQ(sum, 3.0);  // (0,1) + (1,0)
  EXPECT_TRUE(min_cost_assignment({}).empty());
  EXPECT_TRUE(min_cost_assignment({{}, {}}).empty());
  // Against every permutation of a random 6 x 6.
  std::vector<std::vector<double>> m(6, std::vector<double>(6));
  unsigned seed = 12345;
  for (auto& row : m)
    for (double& x : row) x = ((seed = seed * 1103515245u + 12345u) >> 8) % 1000 / 10.0;
  std::vector<int> perm = {0, 1, 2, 3, 4, 5};
  double best = 1e18;
  do {
    double s = 0;
    for (size_t i = 0; i < 6; ++i) s += m[i][static_cast<size_t>(perm[i])];
    best = std::min(best, s);
  } while (std::next_permutation(perm.begin(), perm.end()));
  double got = 0;
  for (const auto& [i, j] : max_score_assignment(m)) got -= m[static_cast<size_t>(i)][static_cast<size_t>(j)];
  for (const auto& [i, j] : min_cost_assignment(m)) got += 2 * m[static_cast<size_t>(i)][static_cast<size_t>(j)];
  double worst = -1e18;
  std::sort(perm.begin(), perm.end());
  do {
    double s = 0;
    for (size_t i = 0; i < 6; ++i) s += m[i][static_cast<size_t>(perm[i])];
    worst = std::max(worst, s);
  } while (std::next_permutation(perm.begin(), perm.end()));
  EXPECT_NEAR(got, 2 * best - worst, 1e-9);
}

}  // namespace
}  // namespace voxeld::eval
