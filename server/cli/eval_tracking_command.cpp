#include "cli/eval_tracking_command.h"

#include <malloc.h>
#include <sys/mman.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>

#include "common/error.h"
#include "common/text.h"
#include "eval/tracking_eval.h"
#include "format/tracking_json.h"

namespace voxeld::cli {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

eval::TrackingClass class_of(const std::string& name) {
  std::string lower = name;
  for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (lower == "car") return eval::TrackingClass::Car;
  if (lower == "pedestrian") return eval::TrackingClass::Pedestrian;
  throw invalid_input("eval-tracking: --classes " + name +
                      ": the KITTI tracking benchmark scores Car and Pedestrian only");
}

std::string percent(double fraction) {
  char s[32];
  std::snprintf(s, sizeof(s), "%.2f", 100 * fraction);
  return s;
}

void print_devkit(const std::string& name, const eval::DevkitTrackingResult& r) {
  if (!r.evaluated) {
    std::printf("%-11s not evaluated: %s\n", name.c_str(), r.message.c_str());
    return;
  }
  std::printf("%-11s %7s %7s %7s %7s %7s %7s %6s %6s %5ld %5ld %6ld %6ld %6ld\n", name.c_str(), percent(r.mota).c_str(),
              percent(r.motp).c_str(), percent(r.moda).c_str(), percent(r.modp).c_str(), percent(r.recall).c_str(),
              percent(r.precision).c_str(), percent(r.mt).c_str(), percent(r.ml).c_str(), r.ids, r.frag, r.tp, r.fp,
              r.fn);
}

void print_trackeval(const std::string& name, const eval::TrackEvalResult& r) {
  using eval::TrackEvalResult;
  std::printf("%-11s %7s %7s %7s %7s %7s %7s %5ld %5ld %6ld %6ld %6ld\n", name.c_str(),
              percent(TrackEvalResult::mean(r.hota)).c_str(), percent(TrackEvalResult::mean(r.det_a)).c_str(),
              percent(TrackEvalResult::mean(r.ass_a)).c_str(), percent(TrackEvalResult::mean(r.loc_a)).c_str(),
              percent(r.mota).c_str(), percent(r.idf1).c_str(), r.idsw, r.frag, r.mt, r.pt, r.ml);
}

// The heap the scoring will use, grown once and its pages populated in one call: a page first touched costs a
// fault each, about 9 us in a VM, most of a small set's time. Freed blocks are kept for reuse, not handed back.
void prepare_heap(size_t bytes) {
  mallopt(M_MMAP_THRESHOLD, 256 << 20);
  mallopt(M_TRIM_THRESHOLD, 512 << 20);
  if (bytes < (64u << 10)) return;
  if (char* block = static_cast<char*>(malloc(bytes))) {
    const uintptr_t page = 4096, from = (reinterpret_cast<uintptr_t>(block) + page - 1) & ~(page - 1);
    madvise(reinterpret_cast<void*>(from), bytes - page, 23 /* MADV_POPULATE_WRITE, Linux 5.14; else a no-op */);
    free(block);
  }
}

}  // namespace

int run_eval_tracking(const EvalTrackingArgs& args) {
  const auto start = std::chrono::steady_clock::now();
  std::string seqmap_path = args.seqmap;
  const fs::path beside = fs::path(args.gt_dir).lexically_normal().parent_path() / "evaluate_tracking.seqmap";
  if (seqmap_path.empty() && fs::is_regular_file(beside)) seqmap_path = beside.string();
  const std::vector<SeqmapEntry> seqmap =
      seqmap_path.empty() ? eval::seqmap_from_labels(args.gt_dir) : read_seqmap(seqmap_path);
  // What the lines will take parsed (about 0.7 of their text) and what scoring them adds.
  size_t text_bytes = 0;
  for (const SeqmapEntry& e : seqmap)
    for (const std::string& dir : {args.gt_dir, args.det_dir}) {
      std::error_code ec;
      const uintmax_t n = fs::file_size(fs::path(dir) / (e.sequence + ".txt"), ec);
      if (!ec) text_bytes += static_cast<size_t>(n);
    }
  prepare_heap(text_bytes / 64 * sizeof(eval::TrackingBox) + (256u << 10));
  std::vector<eval::TrackingClass> classes;
  for (const std::string& c : args.classes) classes.push_back(class_of(c));
  // The results first: by the devkit's rules alone, labels are read only where they have a track to score.
  std::vector<eval::TrackingSequence> sequences = eval::read_tracking_results(args.det_dir, seqmap, args.sequences);
  const bool labels_needed = args.protocol != "devkit" ||
                             std::any_of(classes.begin(), classes.end(),
                                         [&](eval::TrackingClass c) { return eval::devkit_has_tracks(sequences, c); });
  if (labels_needed) eval::read_tracking_ground_truth(args.gt_dir, sequences);
  long frames = 0;
  std::string names;
  for (const auto& s : sequences) {
    frames += s.last - s.first + 1;
    names += (names.empty() ? "" : ",") + s.name;
  }
  std::printf("%zu sequences (%s), seqmap %s\n", sequences.size(), names.c_str(),
              seqmap_path.empty() ? "from the labels (frames 0 .. the last labelled)" : seqmap_path.c_str());

  json out = {{"sequences", json::array()}};
  for (const auto& s : sequences) out["sequences"].push_back(s.name);
  const bool devkit = args.protocol != "trackeval", trackeval = args.protocol != "devkit";
  const bool json_wanted = !args.json_out.empty();
  if (devkit) {
    std::printf("\nKITTI tracking devkit (evaluate_tracking.py: IoU 0.5 on the image box, %ld frames)\n", frames);
    std::printf("%-11s %7s %7s %7s %7s %7s %7s %6s %6s %5s %5s %6s %6s %6s\n", "class", "MOTA", "MOTP", "MODA", "MODP",
                "recall", "prec", "MT", "ML", "IDS", "FRAG", "TP", "FP", "FN");
    json block = {{"classes", json::object()}, {"per_sequence", json::object()}};
    for (eval::TrackingClass c : classes) {
      const eval::DevkitTrackingResult r = eval::evaluate_tracking_devkit(sequences, c);
      print_devkit(eval::tracking_class_name(c), r);
      block["classes"][eval::tracking_class_name(c)] = format::devkit_tracking_json(r);
      // Each sequence's own figures go to the JSON only.
      for (const auto& s : sequences)
        if (json_wanted)
          block["per_sequence"][s.name][eval::tracking_class_name(c)] =
              format::devkit_tracking_json(eval::evaluate_tracking_devkit({&s}, c));
    }
    out["kitti_devkit"] = block;
  }
  if (trackeval) {
    std::printf("\nTrackEval (Kitti2DBox: HOTA over alpha 0.05..0.95, CLEAR, Identity)\n");
    std::printf("%-11s %7s %7s %7s %7s %7s %7s %5s %5s %6s %6s %6s\n", "class", "HOTA", "DetA", "AssA", "LocA", "MOTA",
                "IDF1", "IDSW", "Frag", "MT", "PT", "ML");
    json block = {{"classes", json::object()}, {"per_sequence", json::object()}};
    for (eval::TrackingClass c : classes) {
      const eval::TrackEvalResult r = eval::evaluate_tracking_trackeval(sequences, c);
      print_trackeval(eval::tracking_class_name(c), r);
      block["classes"][eval::tracking_class_name(c)] = format::trackeval_json(r, true);
      for (const auto& s : sequences)
        if (json_wanted)
          block["per_sequence"][s.name][eval::tracking_class_name(c)] =
              format::trackeval_json(eval::evaluate_tracking_trackeval({&s}, c), false);
    }
    out["trackeval"] = block;
  }
  std::printf("(percent; the devkit's MT and ML are shares of the trajectories, TrackEval's MT, PT and ML counts)\n");
  if (!args.json_out.empty()) {
    text::write_file_atomic(args.json_out, out.dump(2) + "\n");
    std::printf("JSON: %s\n", args.json_out.c_str());
  }
  std::printf("scored in %.3f s\n", std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  return 0;
}

}  // namespace voxeld::cli
