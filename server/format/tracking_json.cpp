#include "format/tracking_json.h"

#include <cmath>

namespace voxeld::format {
namespace {

// JSON has no infinity: the devkit's -inf MOTA (no ground truth) is null.
nlohmann::json number(double x) {
  return std::isfinite(x) ? nlohmann::json(x) : nlohmann::json(nullptr);
}

nlohmann::json array(const eval::AlphaArray& a) {
  nlohmann::json out = nlohmann::json::array();
  for (double x : a) out.push_back(x);
  return out;
}

}  // namespace

nlohmann::json devkit_tracking_json(const eval::DevkitTrackingResult& r) {
  if (!r.evaluated) return {{"evaluated", false}, {"message", r.message}};
  return {{"evaluated", true},
          {"MOTA", number(r.mota)},
          {"MOTP", number(r.motp)},
          {"MOTAL", number(r.motal)},
          {"MODA", number(r.moda)},
          {"MODP", number(r.modp)},
          {"recall", r.recall},
          {"precision", r.precision},
          {"F1", r.f1},
          {"FAR", r.far},
          {"MT", r.mt},
          {"PT", r.pt},
          {"ML", r.ml},
          {"TP", r.tp},
          {"ignored_TP", r.ignored_tp},
          {"FP", r.fp},
          {"FN", r.fn},
          {"IDS", r.ids},
          {"ignored_FN", r.ignored_fn},
          {"FRAG", r.frag},
          {"gt_objects_total", r.n_gt + r.n_gt_ignored},
          {"gt_objects_ignored", r.n_gt_ignored},
          {"gt_trajectories", r.gt_trajectories},
          {"tracker_objects_total", r.n_tr},
          {"tracker_objects_ignored", r.tracker_objects_ignored},
          {"tracker_trajectories", r.tracker_trajectories},
          {"MT_count", r.mt_count},
          {"PT_count", r.pt_count},
          {"ML_count", r.ml_count},
          {"frames", r.frames_counted}};
}

nlohmann::json trackeval_json(const eval::TrackEvalResult& r, bool per_alpha) {
  using eval::TrackEvalResult;
  nlohmann::json out = {{"HOTA", TrackEvalResult::mean(r.hota)},
                        {"DetA", TrackEvalResult::mean(r.det_a)},
                        {"AssA", TrackEvalResult::mean(r.ass_a)},
                        {"DetRe", TrackEvalResult::mean(r.det_re)},
                        {"DetPr", TrackEvalResult::mean(r.det_pr)},
                        {"AssRe", TrackEvalResult::mean(r.ass_re)},
                        {"AssPr", TrackEvalResult::mean(r.ass_pr)},
                        {"LocA", TrackEvalResult::mean(r.loc_a)},
                        {"OWTA", TrackEvalResult::mean(r.owta)},
                        {"HOTA(0)", r.hota0},
                        {"LocA(0)", r.loc_a0},
                        {"HOTALocA(0)", r.hota_loc_a0},
                        {"MOTA", r.mota},
                        {"MOTP", r.motp},
                        {"MODA", r.moda},
                        {"CLR_Re", r.clr_re},
                        {"CLR_Pr", r.clr_pr},
                        {"MTR", r.mtr},
                        {"PTR", r.ptr},
                        {"MLR", r.mlr},
                        {"sMOTA", r.smota},
                        {"CLR_F1", r.clr_f1},
                        {"FP_per_frame", r.fp_per_frame},
                        {"MOTAL", r.motal},
                        {"MOTP_sum", r.motp_sum},
                        {"CLR_TP", r.clr_tp},
                        {"CLR_FN", r.clr_fn},
                        {"CLR_FP", r.clr_fp},
                        {"IDSW", r.idsw},
                        {"MT", r.mt},
                        {"PT", r.pt},
                        {"ML", r.ml},
                        {"Frag", r.frag},
                        {"CLR_Frames", r.clr_frames},
                        {"IDF1", r.idf1},
                        {"IDR", r.idr},
                        {"IDP", r.idp},
                        {"IDTP", r.idtp},
                        {"IDFN", r.idfn},
                        {"IDFP", r.idfp},
                        {"Dets", r.dets},
                        {"GT_Dets", r.gt_dets},
                        {"IDs", r.ids},
                        {"GT_IDs", r.gt_ids}};
  if (per_alpha) {
    out["per_alpha"] = {{"alpha", array(r.alpha)},    {"HOTA", array(r.hota)},       {"DetA", array(r.det_a)},
                        {"AssA", array(r.ass_a)},     {"DetRe", array(r.det_re)},    {"DetPr", array(r.det_pr)},
                        {"AssRe", array(r.ass_re)},   {"AssPr", array(r.ass_pr)},    {"LocA", array(r.loc_a)},
                        {"OWTA", array(r.owta)},      {"HOTA_TP", array(r.hota_tp)}, {"HOTA_FN", array(r.hota_fn)},
                        {"HOTA_FP", array(r.hota_fp)}};
  }
  return out;
}

}  // namespace voxeld::format
