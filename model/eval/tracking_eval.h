// KITTI tracking evaluation on 2D image boxes, scored two ways, each as its own tool scores it:
//   - the official KITTI tracking devkit (evaluate_tracking.py): CLEAR MOT (MOTA, MOTP, MODA, MODP, MOTAL), ID
//     switches, fragmentations, MT/PT/ML, precision, recall; the default;
//   - TrackEval (Kitti2DBox): HOTA (DetA, AssA, LocA, ... at 19 alphas), its own CLEAR, Identity (IDF1) and counts.
// Their rules differ on purpose (Vans, sitting persons, the frame count, when an ID switch counts); each is kept,
// quirks included, so a figure here is the figure that tool prints. ../shared/kitti_tracking_vectors holds the
// vectors they are checked against (tests/unit/tracking_eval_test.cpp).
#pragma once

#include <array>
#include <string>
#include <string_view>
#include <vector>

#include "kitti/tracking_label.h"

namespace voxeld::eval {

enum class TrackingClass { Car, Pedestrian };
const char* tracking_class_name(TrackingClass c);  // car, pedestrian

// What both tools read of a line: the frame, the track, the type, the levels and the image box (neither scores
// the 3D box or the score). Small, so a sequence's lines stay in few pages.
struct TrackingBox {
  int frame = 0;
  int track_id = -1;
  int truncation = 0;  // int(float(field)), as both tools read it
  int occlusion = 0;
  Box2D box;
  std::string type;  // lower case, as both tools compare it
};
TrackingBox tracking_box(const TrackedObject& t);

// A tracking file's lines as the tools read them. Every field must be a number where one belongs (the error names
// the file, the line and the field); the 3D box and the score are checked but not converted.
std::vector<TrackingBox> read_tracking_boxes(const std::string& path);
std::vector<TrackingBox> parse_tracking_boxes(std::string_view content, const std::string& name);

struct TrackingSequence {
  std::string name;             // 0013
  int first = 0, last = 0;      // the seqmap's columns: the devkit counts last - first + 1 frames, TrackEval `last`
  std::vector<TrackingBox> gt;  // label_02, DontCare included
  std::vector<TrackingBox> results;  // the tracker's lines
};

// The sequences of a seqmap (the devkit's "SSSS empty FIRST LAST" lines) with their ground truth
// (LABEL_DIR/SSSS.txt) and results (RESULT_DIR/SSSS.txt); `only` keeps the named sequences. A missing result file
// is an error naming it (an empty one is a tracker that found nothing).
std::vector<TrackingSequence> read_tracking_sequences(const std::string& label_dir, const std::string& result_dir,
                                                      const std::vector<SeqmapEntry>& seqmap,
                                                      const std::vector<std::string>& only = {});
// The sequences and their results alone.
std::vector<TrackingSequence> read_tracking_results(const std::string& result_dir,
                                                    const std::vector<SeqmapEntry>& seqmap,
                                                    const std::vector<std::string>& only = {});
// The ground truth of sequences read without it (as the devkit reads it: only once the results give it something
// to score).
void read_tracking_ground_truth(const std::string& label_dir, std::vector<TrackingSequence>& sequences);
// Whether the results hold a track of the class as the devkit loads it (a line of the class or its neighbour with
// a track id): where none does, the devkit skips the class without reading its labels.
bool devkit_has_tracks(const std::vector<TrackingSequence>& sequences, TrackingClass cls);
// Without a seqmap: every LABEL_DIR/SSSS.txt, its frames 0 .. the last labelled one.
std::vector<SeqmapEntry> seqmap_from_labels(const std::string& label_dir);

// ---- the devkit ----
struct DevkitTrackingResult {
  bool evaluated = false;  // false: the devkit skips the class (no tracker trajectory of it, or an id twice in a frame)
  std::string message;     // why not
  double mota = 0, motp = 0, motal = 0, moda = 0, modp = 0;  // fractions (1.0 = 100 %)
  double recall = 0, precision = 0, f1 = 0, far = 0;         // FAR: false positives a frame
  double mt = 0, pt = 0, ml = 0;                             // fractions of the trajectories not ignored throughout
  long tp = 0;  // matched pairs, the ignored ones included (as the devkit prints it)
  long ignored_tp = 0, fp = 0, fn = 0, ids = 0, ignored_fn = 0, frag = 0;
  long n_gt = 0;          // ground-truth objects not ignored
  long n_gt_ignored = 0;  // (n_gt + n_gt_ignored = the printed "Ground Truth Objects (Total)")
  long gt_trajectories = 0, gt_trajectories_all_ignored = 0, mt_count = 0, pt_count = 0, ml_count = 0;
  long n_tr = 0, tracker_objects_ignored = 0, tracker_trajectories = 0;
  long frames_counted = 0;   // sum over sequences of last - first + 1
  double total_overlap = 0;  // sum of IoU over matched pairs (MOTP = total_overlap / tp)
};

struct DevkitTrackingOptions {
  double min_overlap = 0.5;
  int max_truncation = 0, max_occlusion = 2;
  double min_height = 25;  // tracker boxes this high or lower, unmatched, are ignored
};

DevkitTrackingResult evaluate_tracking_devkit(const std::vector<TrackingSequence>& sequences, TrackingClass cls,
                                              const DevkitTrackingOptions& options = {});
// The same over some of them (one sequence alone: its own figures), without copying any.
DevkitTrackingResult evaluate_tracking_devkit(const std::vector<const TrackingSequence*>& sequences, TrackingClass cls,
                                              const DevkitTrackingOptions& options = {});

// ---- TrackEval ----
constexpr int kHotaAlphas = 19;  // 0.05, 0.10, ..., 0.95
using AlphaArray = std::array<double, kHotaAlphas>;

struct TrackEvalResult {
  AlphaArray alpha{}, hota{}, det_a{}, ass_a{}, det_re{}, det_pr{}, ass_re{}, ass_pr{}, loc_a{}, owta{};
  AlphaArray hota_tp{}, hota_fn{}, hota_fp{};
  double hota0 = 0, loc_a0 = 0, hota_loc_a0 = 0;
  // CLEAR, TrackEval's way (fractions).
  double mota = 0, motp = 0, moda = 0, clr_re = 0, clr_pr = 0, mtr = 0, ptr = 0, mlr = 0, smota = 0, clr_f1 = 0,
         fp_per_frame = 0, motal = 0, motp_sum = 0;
  long clr_tp = 0, clr_fn = 0, clr_fp = 0, idsw = 0, mt = 0, pt = 0, ml = 0, frag = 0, clr_frames = 0;
  // Identity.
  double idf1 = 0, idr = 0, idp = 0;
  long idtp = 0, idfn = 0, idfp = 0;
  // Count.
  long dets = 0, gt_dets = 0, ids = 0, gt_ids = 0;
  // The HOTA family's headline figures: the mean over the alphas.
  static double mean(const AlphaArray& a);
};

// Throws Error where TrackEval stops with an error: a type outside car, van, truck, pedestrian, person, cyclist,
// tram, misc, dontcare; a frame at or past the sequence's length; an id twice in one frame.
TrackEvalResult evaluate_tracking_trackeval(const std::vector<TrackingSequence>& sequences, TrackingClass cls);
TrackEvalResult evaluate_tracking_trackeval(const std::vector<const TrackingSequence*>& sequences, TrackingClass cls);

}  // namespace voxeld::eval
