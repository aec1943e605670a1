#include "eval/tracking_eval.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <algorithm>
#include <cctype>
#include <cmath>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <limits>
#include <map>
#include <set>
#include <system_error>
#include <unordered_map>

#include "common/assignment.h"
#include "common/error.h"
#include "common/text.h"

namespace voxeld::eval {
namespace {

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

constexpr double kEps = std::numeric_limits<double>::epsilon();  // numpy's finfo('float').eps

}  // namespace

const char* tracking_class_name(TrackingClass c) {
  return c == TrackingClass::Car ? "car" : "pedestrian";
}

TrackingBox tracking_box(const TrackedObject& t) {
  TrackingBox b;
  b.frame = t.frame;
  b.track_id = t.track_id;
  b.truncation = static_cast<int>(t.object.truncated);
  b.occlusion = t.object.occluded;
  b.box = t.object.bbox;
  b.type = lower(t.object.type);
  return b;
}

namespace {

// One line into `out` (nothing for a blank one); throws naming the file, the line and the field.
void parse_tracking_line(std::string_view line, const std::string& name, int line_number,
                         std::vector<TrackingBox>& out) {
  static const char* kFields[] = {"frame", "track_id", "type", "truncated", "occluded", "alpha", "x1", "y1", "x2",
                                  "y2",    "h",        "w",    "l",         "x",        "y",     "z",  "ry", "score"};
  // One pass over the line: the fields split at spaces and tabs, and each field but the type checked to hold only
  // what a number does (its conversion, where the tools use the field, follows). Each byte's class is one lookup:
  // a separator (space, tab, CR), a byte a number may hold, a digit.
  enum : unsigned char { kSeparator = 1, kNumberByte = 2, kDigit = 4 };
  static const std::array<unsigned char, 256> kClass = [] {
    std::array<unsigned char, 256> t{};
    for (const char c : std::string_view(" \t\r")) t[static_cast<unsigned char>(c)] = kSeparator;
    for (const char c : std::string_view("+-.eE")) t[static_cast<unsigned char>(c)] = kNumberByte;
    for (char c = '0'; c <= '9'; ++c) t[static_cast<unsigned char>(c)] = kNumberByte | kDigit;
    return t;
  }();
  std::string_view f[19];
  size_t count = 0, bad = 19;  // the first field holding what no number does
  const char* p = line.data();
  const char* const end = p + line.size();
  while (p < end && count < 19) {
    while (p < end && (kClass[static_cast<unsigned char>(*p)] & kSeparator)) ++p;
    if (p == end) break;
    const char* const start = p;
    unsigned all = kNumberByte, any = 0;  // the classes every byte has, and those some byte has
    for (unsigned c; p < end && !((c = kClass[static_cast<unsigned char>(*p)]) & kSeparator); ++p) {
      all &= c;
      any |= c;
    }
    if (!((all & kNumberByte) && (any & kDigit)) && count != 2 && bad == 19) bad = count;  // a digit, no letter
    f[count++] = std::string_view(start, static_cast<size_t>(p - start));
  }
  if (count == 0) return;
  if (count != 17 && count != 18)
    throw parse_error(name, line_number, "line",
                      (count > 18 ? std::string("more than 18") : std::to_string(count)) +
                          " fields, expected 17 (labels) or 18 (results with a score)");
  const auto number = [&](size_t i) { return text::parse_double(f[i], name, line_number, kFields[i]); };
  // The integer fields through float, as the devkit reads them ("1.0" is 1); plain digits (nearly all) directly.
  const auto integer = [&](size_t i) {
    const std::string_view v = f[i];
    const size_t from = v.size() > 1 && v[0] == '-' ? 1 : 0;
    if (v.size() - from <= 9) {
      int n = 0;
      size_t k = from;
      for (; k < v.size() && v[k] >= '0' && v[k] <= '9'; ++k) n = n * 10 + (v[k] - '0');
      if (k == v.size() && k > from) return from == 1 ? -n : n;
    }
    return static_cast<int>(number(i));
  };
  TrackingBox& b = out.emplace_back();
  b.frame = integer(0);
  b.track_id = integer(1);
  if (b.frame < 0) throw parse_error(name, line_number, "frame", "must be >= 0");
  b.type.assign(f[2]);
  for (char& ch : b.type)
    if (ch >= 'A' && ch <= 'Z') ch = static_cast<char>(ch - 'A' + 'a');  // ASCII, as both tools' lower() here
  b.truncation = integer(3);
  b.occlusion = integer(4);
  b.box = {number(6), number(7), number(8), number(9)};
  if (bad < count) throw parse_error(name, line_number, kFields[bad], "'" + std::string(f[bad]) + "' is not a number");
}

}  // namespace

std::vector<TrackingBox> parse_tracking_boxes(std::string_view content, const std::string& name) {
  std::vector<TrackingBox> out;
  out.reserve(static_cast<size_t>(std::count(content.begin(), content.end(), '\n')) + 1);
  int line_number = 0;
  for (size_t start = 0; start < content.size();) {
    size_t end = content.find('\n', start);
    if (end == std::string_view::npos) end = content.size();
    parse_tracking_line(content.substr(start, end - start), name, ++line_number, out);
    start = end + 1;
  }
  return out;
}

std::vector<TrackingBox> read_tracking_boxes(const std::string& path) {
  // Read through one small buffer, a line at a time: the file never held whole in memory (a page of memory
  // touched for the first time costs microseconds in a VM; a set's files are 700 KB).
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    if (errno == ENOENT) throw not_found(path + ": no such file");
    throw io_error(path + ": cannot open: " + std::generic_category().message(errno));
  }
  struct stat st {};
  std::vector<TrackingBox> out;
  if (::fstat(fd, &st) == 0 && st.st_size > 0) out.reserve(static_cast<size_t>(st.st_size) / 64 + 16);
  static thread_local char buffer[1 << 16];
  std::string carry;  // a line cut by the buffer's end
  int line_number = 0;
  try {
    while (true) {
      const ssize_t n = ::read(fd, buffer, sizeof(buffer));
      if (n < 0 && errno == EINTR) continue;
      if (n < 0) throw io_error(path + ": read failed: " + std::generic_category().message(errno));
      if (n == 0) break;
      const std::string_view chunk(buffer, static_cast<size_t>(n));
      size_t start = 0;
      for (size_t end; (end = chunk.find('\n', start)) != std::string_view::npos; start = end + 1) {
        if (carry.empty()) {
          parse_tracking_line(chunk.substr(start, end - start), path, ++line_number, out);
        } else {
          carry.append(chunk.substr(start, end - start));
          parse_tracking_line(carry, path, ++line_number, out);
          carry.clear();
        }
      }
      carry.append(chunk.substr(start));
    }
    if (!carry.empty()) parse_tracking_line(carry, path, ++line_number, out);
  } catch (...) {
    ::close(fd);
    throw;
  }
  ::close(fd);
  return out;
}

std::vector<TrackingSequence> read_tracking_results(const std::string& result_dir,
                                                    const std::vector<SeqmapEntry>& seqmap,
                                                    const std::vector<std::string>& only) {
  namespace fs = std::filesystem;
  std::vector<TrackingSequence> out;
  for (const SeqmapEntry& e : seqmap) {
    if (!only.empty() && std::find(only.begin(), only.end(), e.sequence) == only.end()) continue;
    TrackingSequence s;
    s.name = e.sequence;
    s.first = e.first;
    s.last = e.last;
    const fs::path results = fs::path(result_dir) / (e.sequence + ".txt");
    if (!fs::is_regular_file(results))
      throw not_found("no results for sequence " + e.sequence + ": " + results.string() +
                      " (write an empty file for a sequence the tracker found nothing in)");
    out.push_back(std::move(s));
  }
  for (const std::string& name : only)
    if (std::none_of(out.begin(), out.end(), [&](const TrackingSequence& s) { return s.name == name; }))
      throw not_found("sequence " + name + " is not in the seqmap");
  for (TrackingSequence& s : out) s.results = read_tracking_boxes((fs::path(result_dir) / (s.name + ".txt")).string());
  return out;
}

std::vector<TrackingSequence> read_tracking_sequences(const std::string& label_dir, const std::string& result_dir,
                                                      const std::vector<SeqmapEntry>& seqmap,
                                                      const std::vector<std::string>& only) {
  std::vector<TrackingSequence> out = read_tracking_results(result_dir, seqmap, only);
  read_tracking_ground_truth(label_dir, out);
  return out;
}

void read_tracking_ground_truth(const std::string& label_dir, std::vector<TrackingSequence>& sequences) {
  for (TrackingSequence& s : sequences)
    s.gt = read_tracking_boxes((std::filesystem::path(label_dir) / (s.name + ".txt")).string());
}

bool devkit_has_tracks(const std::vector<TrackingSequence>& sequences, TrackingClass cls) {
  const char* a = cls == TrackingClass::Car ? "car" : "pedestrian";
  const char* b = cls == TrackingClass::Car ? "van" : "person_sitting";
  for (const TrackingSequence& s : sequences)
    for (const TrackingBox& t : s.results)
      if (t.type != "dontcare" && t.track_id != -1 &&
          (t.type.find(a) != std::string::npos || t.type.find(b) != std::string::npos))
        return true;
  return false;
}

std::vector<SeqmapEntry> seqmap_from_labels(const std::string& label_dir) {
  namespace fs = std::filesystem;
  std::vector<SeqmapEntry> out;
  if (!fs::is_directory(label_dir)) throw not_found("no label directory " + label_dir);
  for (const auto& entry : fs::directory_iterator(label_dir)) {
    const std::string stem = entry.path().stem().string();
    if (entry.path().extension() != ".txt" || stem.size() != 4 ||
        !std::all_of(stem.begin(), stem.end(), [](char c) { return std::isdigit(static_cast<unsigned char>(c)); }))
      continue;
    int last = 0;
    for (const TrackingBox& t : read_tracking_boxes(entry.path().string())) last = std::max(last, t.frame + 1);
    out.push_back({stem, 0, last});
  }
  std::sort(out.begin(), out.end(), [](const SeqmapEntry& a, const SeqmapEntry& b) { return a.sequence < b.sequence; });
  if (out.empty()) throw not_found("no SSSS.txt label files in " + label_dir);
  return out;
}

// ===================================== the devkit (evaluate_tracking.py) =====================================
namespace {

// A line the devkit loaded for the class, and what the frame's matching marks on it.
struct DevkitObject {
  const TrackingBox* line = nullptr;
  int tracker = -1;    // the matched tracker id (ground truth)
  bool valid = false;  // matched (tracker)
  int track_id() const { return line->track_id; }
  const std::string& type() const { return line->type; }
  const Box2D& box() const { return line->box; }
};

// Per frame the objects the devkit loads for a class: the class and its neighbour (Car: Van; Pedestrian:
// Person_sitting) and DontCare, by case-insensitive substring of the type, as it reads them.
struct DevkitSequence {
  std::vector<std::vector<DevkitObject>> frames;
  long trajectories = 0;
  int duplicate_frame = -1;  // a (frame, id) twice in the tracker's lines: the frame of the first repeat
};

DevkitSequence devkit_load(const std::vector<TrackingBox>& lines, TrackingClass cls, int n_frames, bool is_gt,
                           const std::string& sequence) {
  const char* const car[] = {"car", "van", "dontcare"};
  const char* const pedestrian[] = {"pedestrian", "person_sitting", "dontcare"};
  const char* const* classes = cls == TrackingClass::Car ? car : pedestrian;
  DevkitSequence s;
  s.frames.resize(static_cast<size_t>(n_frames));
  std::vector<std::array<int, 3>> keys;  // (frame, id, line): a repeat is found by sorting, not a tree a line
  std::vector<int> ids;
  for (size_t index = 0; index < lines.size(); ++index) {
    const TrackingBox& line = lines[index];
    const std::string& type = line.type;
    if (type.find(classes[0]) == std::string::npos && type.find(classes[1]) == std::string::npos &&
        type.find(classes[2]) == std::string::npos)
      continue;
    if (line.track_id == -1 && type != "dontcare") continue;
    size_t at = static_cast<size_t>(line.frame);
    if (at >= s.frames.size()) {
      // The devkit grows its frame list by at least 500 and fails past that.
      s.frames.resize(s.frames.size() + std::max<size_t>(500, at - s.frames.size()));
      if (at >= s.frames.size())
        throw invalid_input("sequence " + sequence + ": frame " + std::to_string(line.frame) +
                            " lies more than 500 frames past the seqmap's end (the devkit stops there)");
    }
    if (!is_gt) keys.push_back({line.frame, line.track_id, static_cast<int>(index)});
    s.frames[at].push_back({&line});
    if (type != "dontcare") ids.push_back(line.track_id);
  }
  std::sort(keys.begin(), keys.end());
  int first_repeat = -1;
  for (size_t i = 1; i < keys.size(); ++i)
    if (keys[i][0] == keys[i - 1][0] && keys[i][1] == keys[i - 1][1] &&
        (first_repeat < 0 || keys[i][2] < first_repeat)) {
      first_repeat = keys[i][2];
      s.duplicate_frame = keys[i][0];
    }
  std::sort(ids.begin(), ids.end());
  s.trajectories = std::unique(ids.begin(), ids.end()) - ids.begin();
  return s;
}

// The devkit's boxoverlap: IoU ("union"), or the intersection over a's area ("a", a DontCare region as b).
double devkit_overlap(const Box2D& a, const Box2D& b, bool over_a) {
  const double x1 = std::max(a.x1, b.x1), y1 = std::max(a.y1, b.y1);
  const double x2 = std::min(a.x2, b.x2), y2 = std::min(a.y2, b.y2);
  const double w = x2 - x1, h = y2 - y1;
  if (w <= 0. || h <= 0.) return 0.;
  const double inter = w * h;
  const double aarea = (a.x2 - a.x1) * (a.y2 - a.y1);
  const double barea = (b.x2 - b.x1) * (b.y2 - b.y1);
  return over_a ? inter / aarea : inter / (aarea + barea - inter);
}

// A ground-truth trajectory: the tracker id matched in each frame it is present (-1 none), and whether ignored.
struct Trajectory {
  std::vector<int> tracker;
  std::vector<char> ignored;
};

struct DevkitCounts {
  long tp = 0, itp = 0, fp = 0, fn = 0, ifn = 0, n_gt = 0, n_igt = 0, n_tr = 0, n_itr = 0;
  double total_cost = 0, modp_sum = 0;
};

bool devkit_ignored_gt(const DevkitObject& g, TrackingClass cls, const DevkitTrackingOptions& o) {
  return g.line->occlusion > o.max_occlusion || g.line->truncation > o.max_truncation ||
         (cls == TrackingClass::Car && g.type() == "van") ||
         (cls == TrackingClass::Pedestrian && g.type() == "person_sitting");
}

// One frame: match, mark what is ignored, count (compute3rdPartyMetrics' frame loop).
void devkit_frame(std::vector<DevkitObject>& all_gt, std::vector<DevkitObject>& t, TrackingClass cls,
                  const DevkitTrackingOptions& o, DevkitCounts& c, std::unordered_map<int, Trajectory>& trajectories,
                  std::vector<int>& order) {
  // The frame's working vectors, kept from frame to frame (a thousand frames allocated them a thousand times).
  struct Scratch {
    std::vector<DevkitObject*> g, dc;
    std::vector<std::vector<double>> cost;
    std::vector<Trajectory*> of;
    std::vector<double> tmpcs;
  };
  static thread_local Scratch scratch;
  std::vector<DevkitObject*>& g = scratch.g;
  std::vector<DevkitObject*>& dc = scratch.dc;
  g.clear();
  dc.clear();
  for (DevkitObject& x : all_gt) (x.type() == "dontcare" ? dc : g).push_back(&x);
  c.n_gt += static_cast<long>(g.size());
  c.n_tr += static_cast<long>(t.size());
  constexpr double kMaxCost = 1e9;
  std::vector<std::vector<double>>& cost = scratch.cost;
  cost.resize(g.size());
  std::vector<Trajectory*>& of = scratch.of;  // each ground-truth object's trajectory
  of.assign(g.size(), nullptr);
  for (size_t gi = 0; gi < g.size(); ++gi) {
    DevkitObject* gg = g[gi];
    gg->tracker = -1;
    std::vector<double>& row = cost[gi];
    row.resize(t.size());
    for (size_t ti = 0; ti < t.size(); ++ti) {
      const double cc = 1 - devkit_overlap(gg->box(), t[ti].box(), false);
      row[ti] = cc <= o.min_overlap ? cc : kMaxCost;
    }
    const auto [it, fresh] = trajectories.try_emplace(gg->track_id());
    if (fresh) order.push_back(gg->track_id());
    of[gi] = &it->second;
    of[gi]->tracker.push_back(-1);
    of[gi]->ignored.push_back(0);
  }
  const std::vector<std::pair<int, int>> pairs = min_cost_assignment(cost);
  long tmptp = 0;
  double tmpc = 0;
  std::vector<double>& tmpcs = scratch.tmpcs;
  tmpcs.assign(g.size(), 0.0);
  for (const auto& [row, col] : pairs) {
    const double cc = cost[static_cast<size_t>(row)][static_cast<size_t>(col)];
    DevkitObject& gg = *g[static_cast<size_t>(row)];
    if (cc < kMaxCost) {
      DevkitObject& tt = t[static_cast<size_t>(col)];
      gg.tracker = tt.track_id();
      tt.valid = true;
      c.total_cost += 1 - cc;
      tmpc += 1 - cc;
      tmpcs[static_cast<size_t>(row)] = 1 - cc;
      of[static_cast<size_t>(row)]->tracker.back() = tt.track_id();
      ++c.tp;
      ++tmptp;
    } else {
      gg.tracker = -1;
      ++c.fn;
    }
  }
  // Tracker boxes of the neighbouring class, too small, or mostly inside a DontCare region, unmatched: ignored.
  long nignoredtracker = 0;
  for (DevkitObject& tt : t) {
    if (tt.valid) continue;
    const double height = std::abs(tt.box().y1 - tt.box().y2);
    if ((cls == TrackingClass::Car && tt.type() == "van") ||
        (cls == TrackingClass::Pedestrian && tt.type() == "person_sitting") || height <= o.min_height) {
      ++nignoredtracker;
      continue;
    }
    for (const DevkitObject* d : dc) {
      if (devkit_overlap(tt.box(), d->box(), true) > 0.5) {
        ++nignoredtracker;
        break;
      }
    }
  }
  // Ground truth truncated, occluded or of the neighbouring class: an ignored FN or an ignored TP. (A matched
  // tracker box is never ignored, so the devkit's "ignored pairs" are always none.)
  long ignoredfn = 0, nignoredtp = 0;
  for (size_t gi = 0; gi < g.size(); ++gi) {
    const DevkitObject& gg = *g[gi];
    if (!devkit_ignored_gt(gg, cls, o)) continue;
    of[gi]->ignored.back() = 1;
    if (gg.tracker < 0) {
      ++ignoredfn;
    } else {
      ++nignoredtp;
      tmpc -= tmpcs[gi];
    }
  }
  tmptp -= nignoredtp;
  c.itp += nignoredtp;
  c.n_gt -= ignoredfn + nignoredtp;
  c.n_igt += ignoredfn + nignoredtp;
  c.n_itr += nignoredtracker;
  c.fn += static_cast<long>(g.size()) - static_cast<long>(pairs.size()) - ignoredfn;
  c.ifn += ignoredfn;
  c.fp += static_cast<long>(t.size()) - tmptp - nignoredtracker - nignoredtp;
  c.modp_sum += tmptp != 0 ? tmpc / static_cast<double>(tmptp) : 1.0;
}

struct TrajectoryCounts {
  long mt = 0, pt = 0, ml = 0, ids = 0, frag = 0, all_ignored = 0;
};

// MT/PT/ML, ID switches and fragmentations of one trajectory, as the devkit's loop counts them.
void devkit_trajectory(const Trajectory& tr, TrajectoryCounts& c) {
  const std::vector<int>& g = tr.tracker;
  const std::vector<char>& ign = tr.ignored;
  const size_t n = g.size();
  if (std::all_of(ign.begin(), ign.end(), [](char x) { return x != 0; })) {
    ++c.all_ignored;
    return;
  }
  if (std::all_of(g.begin(), g.end(), [](int x) { return x == -1; })) {
    ++c.ml;
    return;
  }
  int last_id = g[0];
  long tracked = g[0] >= 0 ? 1 : 0;
  size_t f = 1;
  for (; f < n; ++f) {
    if (ign[f]) {
      last_id = -1;
      continue;
    }
    if (last_id != g[f] && last_id != -1 && g[f] != -1 && g[f - 1] != -1) ++c.ids;
    if (f < n - 1 && g[f - 1] != g[f] && last_id != -1 && g[f] != -1 && g[f + 1] != -1) ++c.frag;
    if (g[f] != -1) {
      ++tracked;
      last_id = g[f];
    }
  }
  f = n - 1;  // Python's loop variable after the loop: the last frame
  if (n > 1 && g[f - 1] != g[f] && last_id != -1 && g[f] != -1 && !ign[f]) ++c.frag;
  const long ignored = std::count(ign.begin(), ign.end(), 1);
  const double ratio = static_cast<double>(tracked) / static_cast<double>(static_cast<long>(n) - ignored);
  if (ratio > 0.8)
    ++c.mt;
  else if (ratio < 0.2)
    ++c.ml;
  else
    ++c.pt;
}

}  // namespace

namespace {
std::vector<const TrackingSequence*> all_of(const std::vector<TrackingSequence>& sequences) {
  std::vector<const TrackingSequence*> out;
  for (const TrackingSequence& s : sequences) out.push_back(&s);
  return out;
}
}  // namespace

DevkitTrackingResult evaluate_tracking_devkit(const std::vector<TrackingSequence>& sequences, TrackingClass cls,
                                              const DevkitTrackingOptions& options) {
  return evaluate_tracking_devkit(all_of(sequences), cls, options);
}

TrackEvalResult evaluate_tracking_trackeval(const std::vector<TrackingSequence>& sequences, TrackingClass cls) {
  return evaluate_tracking_trackeval(all_of(sequences), cls);
}

DevkitTrackingResult evaluate_tracking_devkit(const std::vector<const TrackingSequence*>& sequences, TrackingClass cls,
                                              const DevkitTrackingOptions& options) {
  DevkitTrackingResult r;
  std::vector<DevkitSequence> gt, tracker;
  for (const TrackingSequence* sequence : sequences) {
    const TrackingSequence& s = *sequence;
    const int n_frames = s.last - s.first + 1;
    gt.push_back(devkit_load(s.gt, cls, n_frames, true, s.name));
    tracker.push_back(devkit_load(s.results, cls, n_frames, false, s.name));
    r.gt_trajectories += gt.back().trajectories;
    r.tracker_trajectories += tracker.back().trajectories;
    r.frames_counted += n_frames;
    if (tracker.back().duplicate_frame >= 0 && r.message.empty())
      r.message = "track ids are not unique for sequence " + s.name + ": frame " +
                  std::to_string(tracker.back().duplicate_frame);
  }
  if (!r.message.empty()) return r;
  if (r.tracker_trajectories == 0) {
    r.message = "no tracker trajectory of this class (the devkit skips it)";
    return r;
  }
  r.evaluated = true;
  DevkitCounts c;
  TrajectoryCounts tc;
  for (size_t s = 0; s < sequences.size(); ++s) {
    std::unordered_map<int, Trajectory> trajectories;
    std::vector<int> order;  // first appearance: the devkit's dict order (the counts do not depend on it)
    for (size_t f = 0; f < gt[s].frames.size(); ++f) {
      std::vector<DevkitObject> none;
      std::vector<DevkitObject>& t = f < tracker[s].frames.size() ? tracker[s].frames[f] : none;
      devkit_frame(gt[s].frames[f], t, cls, options, c, trajectories, order);
    }
    for (int id : order) devkit_trajectory(trajectories[id], tc);
  }
  r.tp = c.tp;
  r.ignored_tp = c.itp;
  r.fp = c.fp;
  r.fn = c.fn;
  r.ignored_fn = c.ifn;
  r.n_gt = c.n_gt;
  r.n_gt_ignored = c.n_igt;
  r.n_tr = c.n_tr;
  r.tracker_objects_ignored = c.n_itr;
  r.total_overlap = c.total_cost;
  r.ids = tc.ids;
  r.frag = tc.frag;
  r.mt_count = tc.mt;
  r.pt_count = tc.pt;
  r.ml_count = tc.ml;
  r.gt_trajectories_all_ignored = tc.all_ignored;
  const long counted = r.gt_trajectories - tc.all_ignored;
  if (counted > 0) {
    r.mt = static_cast<double>(tc.mt) / static_cast<double>(counted);
    r.pt = static_cast<double>(tc.pt) / static_cast<double>(counted);
    r.ml = static_cast<double>(tc.ml) / static_cast<double>(counted);
  }
  const double tp = static_cast<double>(r.tp), fp = static_cast<double>(r.fp), fn = static_cast<double>(r.fn);
  if (r.fp + r.tp != 0 && r.tp + r.fn != 0) {
    r.recall = tp / (tp + fn);
    r.precision = tp / (fp + tp);
  }
  if (r.recall + r.precision != 0) r.f1 = 2. * (r.precision * r.recall) / (r.precision + r.recall);
  const double frames = static_cast<double>(r.frames_counted);
  if (r.frames_counted != 0) {
    r.far = fp / frames;
    r.modp = c.modp_sum / frames;
  }
  const double inf = std::numeric_limits<double>::infinity();
  const double n_gt = static_cast<double>(r.n_gt), ids = static_cast<double>(r.ids);
  r.mota = r.n_gt == 0 ? -inf : 1 - (fn + fp + ids) / n_gt;
  r.moda = r.n_gt == 0 ? -inf : 1 - (fn + fp) / n_gt;
  r.motp = r.tp == 0 ? inf : r.total_overlap / tp;
  r.motal = r.n_gt == 0 ? -inf : 1 - (fn + fp + (r.ids == 0 ? 0.0 : std::log10(ids))) / n_gt;
  return r;
}

// ========================================= TrackEval (Kitti2DBox) =========================================
namespace {

using Matrix = std::vector<std::vector<double>>;

struct RawBox {
  int id = 0, cls = 0;
  Box2D box;
  int truncation = 0, occlusion = 0;
};

// One sequence of one class after TrackEval's preprocessing: ids contiguous from 0, similarity gt x tracker.
struct TrackEvalData {
  int timesteps = 0;
  std::vector<std::vector<int>> gt_ids, tracker_ids;
  std::vector<Matrix> similarity;
  int num_gt_ids = 0, num_tracker_ids = 0;
  long num_gt_dets = 0, num_tracker_dets = 0;
};

int trackeval_class_id(const std::string& type, const std::string& file_name, int line) {
  static const std::map<std::string, int> ids = {{"car", 1},      {"van", 2},     {"truck", 3}, {"pedestrian", 4},
                                                 {"person", 5},   {"cyclist", 6}, {"tram", 7},  {"misc", 8},
                                                 {"dontcare", 9}, {"car_2", 1}};
  const auto it = ids.find(lower(type));
  if (it == ids.end())
    throw parse_error(file_name, line, "type",
                      "'" + type +
                          "' is not a KITTI tracking type (TrackEval stops here): car, van, truck, "
                          "pedestrian, person, cyclist, tram, misc or dontcare");
  return it->second;
}

// TrackEval's _calculate_box_ious (x0y0x1y1), as IoU or as intersection over a's area.
double trackeval_iou(const Box2D& a, const Box2D& b, bool ioa) {
  const double inter = std::max(std::min(a.x2, b.x2) - std::max(a.x1, b.x1), 0.0) *
                       std::max(std::min(a.y2, b.y2) - std::max(a.y1, b.y1), 0.0);
  const double area1 = (a.x2 - a.x1) * (a.y2 - a.y1);
  if (ioa) return area1 > 0 + kEps ? inter / area1 : 0.0;
  const double area2 = (b.x2 - b.x1) * (b.y2 - b.y1);
  double union_area = area1 + area2 - inter;
  double i = inter;
  if (area1 <= kEps || area2 <= kEps || union_area <= kEps) i = 0;
  if (union_area <= kEps) union_area = 1;
  return i / union_area;
}

struct RawSequence {
  std::vector<std::vector<RawBox>> gt, tracker;
  std::vector<std::vector<Box2D>> crowd;  // DontCare regions
};

RawSequence trackeval_load(const TrackingSequence& s) {
  const int n = s.last;
  RawSequence raw;
  raw.gt.resize(static_cast<size_t>(n));
  raw.tracker.resize(static_cast<size_t>(n));
  raw.crowd.resize(static_cast<size_t>(n));
  const auto read = [&](const std::vector<TrackingBox>& lines, bool is_gt) {
    const std::string what = (is_gt ? "ground truth " : "results ") + s.name;
    int line = 0;
    for (const TrackingBox& t : lines) {
      ++line;
      if (is_gt && t.type == "dontcare") {
        if (t.frame < n) raw.crowd[static_cast<size_t>(t.frame)].push_back(t.box);
        continue;
      }
      if (t.track_id < 0) continue;
      RawBox b;
      b.cls = trackeval_class_id(t.type, what, line);
      if (t.frame >= n)
        throw invalid_input(what + ": frame " + std::to_string(t.frame) + " is past the sequence's " +
                            std::to_string(n) + " frames (TrackEval stops here)");
      b.id = t.track_id;
      b.box = t.box;
      b.truncation = t.truncation;
      b.occlusion = t.occlusion;
      (is_gt ? raw.gt : raw.tracker)[static_cast<size_t>(t.frame)].push_back(b);
    }
  };
  read(s.gt, true);
  read(s.results, false);
  return raw;
}

// get_preprocessed_seq_data: the class and its distractor (car: van; pedestrian: person) in the ground truth;
// tracker boxes matched to a distractor, truncated or occluded ground truth are removed, and unmatched ones 25 px
// high or lower or mostly inside a DontCare region; then only the class's unoccluded, untruncated ground truth.
TrackEvalData trackeval_preprocess(const RawSequence& raw, TrackingClass cls, const std::string& name) {
  const int cls_id = cls == TrackingClass::Car ? 1 : 4;
  const int distractor = cls == TrackingClass::Car ? 2 : 5;
  constexpr int kMaxOcclusion = 2, kMaxTruncation = 0;
  constexpr double kMinHeight = 25;
  TrackEvalData d;
  d.timesteps = static_cast<int>(raw.gt.size());
  std::set<int> unique_gt, unique_tracker;
  std::vector<std::vector<int>> gt_raw_ids(raw.gt.size()), tracker_raw_ids(raw.gt.size());
  d.similarity.resize(raw.gt.size());
  for (size_t t = 0; t < raw.gt.size(); ++t) {
    std::vector<const RawBox*> g, tr;
    for (const RawBox& b : raw.gt[t])
      if (b.cls == cls_id || b.cls == distractor) g.push_back(&b);
    for (const RawBox& b : raw.tracker[t])
      if (b.cls == cls_id) tr.push_back(&b);
    Matrix sim(g.size(), std::vector<double>(tr.size()));
    for (size_t i = 0; i < g.size(); ++i)
      for (size_t j = 0; j < tr.size(); ++j) sim[i][j] = trackeval_iou(g[i]->box, tr[j]->box, false);
    std::vector<char> remove(tr.size(), 0), matched(tr.size(), 0);
    if (!g.empty() && !tr.empty()) {
      Matrix score = sim;
      for (auto& row : score)
        for (double& x : row)
          if (x < 0.5 - kEps) x = 0;
      for (const auto& [row, col] : max_score_assignment(score)) {
        if (!(score[static_cast<size_t>(row)][static_cast<size_t>(col)] > 0 + kEps)) continue;
        matched[static_cast<size_t>(col)] = 1;
        const RawBox& gb = *g[static_cast<size_t>(row)];
        if (gb.cls == distractor || gb.occlusion > kMaxOcclusion + kEps || gb.truncation > kMaxTruncation + kEps)
          remove[static_cast<size_t>(col)] = 1;
      }
    }
    for (size_t j = 0; j < tr.size(); ++j) {
      if (matched[j]) continue;
      const Box2D& b = tr[j]->box;
      bool drop = b.y2 - b.y1 <= kMinHeight + kEps;
      for (const Box2D& region : raw.crowd[t]) drop = drop || trackeval_iou(b, region, true) > 0.5 + kEps;
      if (drop) remove[j] = 1;
    }
    std::vector<size_t> keep_g, keep_t;
    for (size_t i = 0; i < g.size(); ++i)
      if (g[i]->occlusion <= kMaxOcclusion && g[i]->truncation <= kMaxTruncation && g[i]->cls == cls_id)
        keep_g.push_back(i);
    for (size_t j = 0; j < tr.size(); ++j)
      if (!remove[j]) keep_t.push_back(j);
    Matrix kept(keep_g.size(), std::vector<double>(keep_t.size()));
    for (size_t i = 0; i < keep_g.size(); ++i) {
      gt_raw_ids[t].push_back(g[keep_g[i]]->id);
      for (size_t j = 0; j < keep_t.size(); ++j) kept[i][j] = sim[keep_g[i]][keep_t[j]];
    }
    for (size_t j : keep_t) tracker_raw_ids[t].push_back(tr[j]->id);
    d.similarity[t] = std::move(kept);
    unique_gt.insert(gt_raw_ids[t].begin(), gt_raw_ids[t].end());
    unique_tracker.insert(tracker_raw_ids[t].begin(), tracker_raw_ids[t].end());
    d.num_gt_dets += static_cast<long>(gt_raw_ids[t].size());
    d.num_tracker_dets += static_cast<long>(tracker_raw_ids[t].size());
    const std::set<int> distinct(tracker_raw_ids[t].begin(), tracker_raw_ids[t].end());
    if (distinct.size() != tracker_raw_ids[t].size())
      throw invalid_input("results " + name + ": frame " + std::to_string(t + 1) +
                          " (TrackEval counts from 1): a track id more than once (TrackEval stops here)");
  }
  // Ids relabelled 0..n-1 in sorted order, as TrackEval does.
  std::map<int, int> gt_map, tracker_map;
  for (int id : unique_gt) gt_map.emplace(id, static_cast<int>(gt_map.size()));
  for (int id : unique_tracker) tracker_map.emplace(id, static_cast<int>(tracker_map.size()));
  d.gt_ids.resize(raw.gt.size());
  d.tracker_ids.resize(raw.gt.size());
  for (size_t t = 0; t < raw.gt.size(); ++t) {
    for (int id : gt_raw_ids[t]) d.gt_ids[t].push_back(gt_map[id]);
    for (int id : tracker_raw_ids[t]) d.tracker_ids[t].push_back(tracker_map[id]);
  }
  d.num_gt_ids = static_cast<int>(gt_map.size());
  d.num_tracker_ids = static_cast<int>(tracker_map.size());
  return d;
}

AlphaArray alphas() {
  AlphaArray a{};
  for (int i = 0; i < kHotaAlphas; ++i) a[static_cast<size_t>(i)] = 0.05 + i * 0.05;  // np.arange(0.05, 0.99, 0.05)
  return a;
}

struct HotaSequence {
  AlphaArray tp{}, fn{}, fp{}, ass_a{}, ass_re{}, ass_pr{}, loc_a{};
};

HotaSequence hota_sequence(const TrackEvalData& d) {
  HotaSequence r;
  const AlphaArray alpha = alphas();
  if (d.num_tracker_dets == 0) {
    r.fn.fill(static_cast<double>(d.num_gt_dets));
    r.loc_a.fill(1.0);
    return r;
  }
  if (d.num_gt_dets == 0) {
    r.fp.fill(static_cast<double>(d.num_tracker_dets));
    r.loc_a.fill(1.0);
    return r;
  }
  const size_t G = static_cast<size_t>(d.num_gt_ids), T = static_cast<size_t>(d.num_tracker_ids);
  Matrix potential(G, std::vector<double>(T, 0.0));
  std::vector<double> gt_count(G, 0), tracker_count(T, 0);
  for (int t = 0; t < d.timesteps; ++t) {
    const Matrix& sim = d.similarity[static_cast<size_t>(t)];
    const auto& gi = d.gt_ids[static_cast<size_t>(t)];
    const auto& ti = d.tracker_ids[static_cast<size_t>(t)];
    std::vector<double> col_sum(ti.size(), 0), row_sum(gi.size(), 0);
    for (size_t i = 0; i < gi.size(); ++i)
      for (size_t j = 0; j < ti.size(); ++j) {
        row_sum[i] += sim[i][j];
        col_sum[j] += sim[i][j];
      }
    for (size_t i = 0; i < gi.size(); ++i)
      for (size_t j = 0; j < ti.size(); ++j) {
        const double denom = col_sum[j] + row_sum[i] - sim[i][j];
        if (denom > 0 + kEps) potential[static_cast<size_t>(gi[i])][static_cast<size_t>(ti[j])] += sim[i][j] / denom;
      }
    for (int id : gi) gt_count[static_cast<size_t>(id)] += 1;
    for (int id : ti) tracker_count[static_cast<size_t>(id)] += 1;
  }
  Matrix alignment(G, std::vector<double>(T));
  for (size_t i = 0; i < G; ++i)
    for (size_t j = 0; j < T; ++j)
      alignment[i][j] = potential[i][j] / (gt_count[i] + tracker_count[j] - potential[i][j]);
  std::vector<Matrix> matches(kHotaAlphas, Matrix(G, std::vector<double>(T, 0.0)));
  for (int t = 0; t < d.timesteps; ++t) {
    const auto& gi = d.gt_ids[static_cast<size_t>(t)];
    const auto& ti = d.tracker_ids[static_cast<size_t>(t)];
    if (gi.empty() || ti.empty()) {
      for (size_t a = 0; a < kHotaAlphas; ++a) {
        r.fp[a] += static_cast<double>(gi.empty() ? ti.size() : 0);
        r.fn[a] += static_cast<double>(gi.empty() ? 0 : gi.size());
      }
      continue;
    }
    const Matrix& sim = d.similarity[static_cast<size_t>(t)];
    Matrix score(gi.size(), std::vector<double>(ti.size()));
    for (size_t i = 0; i < gi.size(); ++i)
      for (size_t j = 0; j < ti.size(); ++j)
        score[i][j] = alignment[static_cast<size_t>(gi[i])][static_cast<size_t>(ti[j])] * sim[i][j];
    const std::vector<std::pair<int, int>> pairs = max_score_assignment(score);
    for (size_t a = 0; a < kHotaAlphas; ++a) {
      long n = 0;
      for (const auto& [i, j] : pairs) {
        const double s = sim[static_cast<size_t>(i)][static_cast<size_t>(j)];
        if (!(s >= alpha[a] - kEps)) continue;
        ++n;
        r.loc_a[a] += s;
        matches[a][static_cast<size_t>(gi[static_cast<size_t>(i)])][static_cast<size_t>(ti[static_cast<size_t>(j)])] +=
            1;
      }
      r.tp[a] += static_cast<double>(n);
      r.fn[a] += static_cast<double>(static_cast<long>(gi.size()) - n);
      r.fp[a] += static_cast<double>(static_cast<long>(ti.size()) - n);
    }
  }
  for (size_t a = 0; a < kHotaAlphas; ++a) {
    double ass_a = 0, ass_re = 0, ass_pr = 0;
    for (size_t i = 0; i < G; ++i)
      for (size_t j = 0; j < T; ++j) {
        const double m = matches[a][i][j];
        if (m == 0) continue;
        ass_a += m * (m / std::max(1.0, gt_count[i] + tracker_count[j] - m));
        ass_re += m * (m / std::max(1.0, gt_count[i]));
        ass_pr += m * (m / std::max(1.0, tracker_count[j]));
      }
    r.ass_a[a] = ass_a / std::max(1.0, r.tp[a]);
    r.ass_re[a] = ass_re / std::max(1.0, r.tp[a]);
    r.ass_pr[a] = ass_pr / std::max(1.0, r.tp[a]);
    r.loc_a[a] = std::max(1e-10, r.loc_a[a]) / std::max(1e-10, r.tp[a]);
  }
  return r;
}

struct ClearSequence {
  long tp = 0, fn = 0, fp = 0, idsw = 0, mt = 0, pt = 0, ml = 0, frag = 0, frames = 0;
  double motp_sum = 0;
};

ClearSequence clear_sequence(const TrackEvalData& d) {
  ClearSequence r;
  if (d.num_tracker_dets == 0) {
    r.fn = d.num_gt_dets;
    r.ml = d.num_gt_ids;
    return r;
  }
  if (d.num_gt_dets == 0) {
    r.fp = d.num_tracker_dets;
    return r;
  }
  const size_t G = static_cast<size_t>(d.num_gt_ids);
  constexpr int kNone = -1;  // numpy's NaN
  std::vector<double> gt_count(G, 0), matched_count(G, 0), frag_count(G, 0);
  std::vector<int> prev_tracker(G, kNone), prev_timestep(G, kNone);
  for (int t = 0; t < d.timesteps; ++t) {
    const auto& gi = d.gt_ids[static_cast<size_t>(t)];
    const auto& ti = d.tracker_ids[static_cast<size_t>(t)];
    if (gi.empty()) {
      r.fp += static_cast<long>(ti.size());
      continue;
    }
    if (ti.empty()) {
      r.fn += static_cast<long>(gi.size());
      for (int id : gi) gt_count[static_cast<size_t>(id)] += 1;
      continue;
    }
    const Matrix& sim = d.similarity[static_cast<size_t>(t)];
    Matrix score(gi.size(), std::vector<double>(ti.size()));
    for (size_t i = 0; i < gi.size(); ++i)
      for (size_t j = 0; j < ti.size(); ++j) {
        const bool continues = prev_timestep[static_cast<size_t>(gi[i])] == ti[j];
        score[i][j] = sim[i][j] < 0.5 - kEps ? 0.0 : 1000.0 * (continues ? 1 : 0) + sim[i][j];
      }
    std::vector<std::pair<int, int>> pairs;
    for (const auto& p : max_score_assignment(score))
      if (score[static_cast<size_t>(p.first)][static_cast<size_t>(p.second)] > 0 + kEps) pairs.push_back(p);
    for (const auto& [i, j] : pairs) {
      const int gid = gi[static_cast<size_t>(i)], tid = ti[static_cast<size_t>(j)];
      if (prev_tracker[static_cast<size_t>(gid)] != kNone && prev_tracker[static_cast<size_t>(gid)] != tid) ++r.idsw;
    }
    for (int id : gi) gt_count[static_cast<size_t>(id)] += 1;
    std::vector<char> previously(G);
    for (size_t k = 0; k < G; ++k) previously[k] = prev_timestep[k] != kNone;
    std::fill(prev_timestep.begin(), prev_timestep.end(), kNone);
    for (const auto& [i, j] : pairs) {
      const size_t gid = static_cast<size_t>(gi[static_cast<size_t>(i)]);
      matched_count[gid] += 1;
      prev_tracker[gid] = ti[static_cast<size_t>(j)];
      prev_timestep[gid] = ti[static_cast<size_t>(j)];
      r.motp_sum += sim[static_cast<size_t>(i)][static_cast<size_t>(j)];
    }
    for (size_t k = 0; k < G; ++k)
      if (!previously[k] && prev_timestep[k] != kNone) frag_count[k] += 1;
    const long n = static_cast<long>(pairs.size());
    r.tp += n;
    r.fn += static_cast<long>(gi.size()) - n;
    r.fp += static_cast<long>(ti.size()) - n;
  }
  for (size_t k = 0; k < G; ++k) {
    if (gt_count[k] > 0) {
      const double ratio = matched_count[k] / gt_count[k];
      if (ratio > 0.8)
        ++r.mt;
      else if (ratio >= 0.2)
        ++r.pt;
    }
    if (frag_count[k] > 0) r.frag += static_cast<long>(frag_count[k]) - 1;
  }
  r.ml = d.num_gt_ids - r.mt - r.pt;
  r.frames = d.timesteps;
  return r;
}

struct IdentitySequence {
  long idtp = 0, idfn = 0, idfp = 0;
};

IdentitySequence identity_sequence(const TrackEvalData& d) {
  IdentitySequence r;
  if (d.num_tracker_dets == 0) {
    r.idfn = d.num_gt_dets;
    return r;
  }
  if (d.num_gt_dets == 0) {
    r.idfp = d.num_tracker_dets;
    return r;
  }
  // The optimal one-to-one matching of ids by frames matched at IoU >= 0.5; IDTP = the frames it keeps.
  Matrix potential(static_cast<size_t>(d.num_gt_ids), std::vector<double>(static_cast<size_t>(d.num_tracker_ids), 0));
  for (int t = 0; t < d.timesteps; ++t) {
    const auto& gi = d.gt_ids[static_cast<size_t>(t)];
    const auto& ti = d.tracker_ids[static_cast<size_t>(t)];
    for (size_t i = 0; i < gi.size(); ++i)
      for (size_t j = 0; j < ti.size(); ++j)
        if (d.similarity[static_cast<size_t>(t)][i][j] >= 0.5)
          potential[static_cast<size_t>(gi[i])][static_cast<size_t>(ti[j])] += 1;
  }
  double kept = 0;
  for (const auto& [i, j] : max_score_assignment(potential))
    kept += potential[static_cast<size_t>(i)][static_cast<size_t>(j)];
  r.idtp = static_cast<long>(kept);
  r.idfn = d.num_gt_dets - r.idtp;
  r.idfp = d.num_tracker_dets - r.idtp;
  return r;
}

}  // namespace

double TrackEvalResult::mean(const AlphaArray& a) {
  double s = 0;
  for (double x : a) s += x;
  return s / kHotaAlphas;
}

TrackEvalResult evaluate_tracking_trackeval(const std::vector<const TrackingSequence*>& sequences, TrackingClass cls) {
  TrackEvalResult r;
  r.alpha = alphas();
  AlphaArray ass_a_sum{}, ass_re_sum{}, ass_pr_sum{}, loc_a_sum{};
  ClearSequence clear;
  IdentitySequence identity;
  for (const TrackingSequence* sequence : sequences) {
    const TrackingSequence& s = *sequence;
    const TrackEvalData d = trackeval_preprocess(trackeval_load(s), cls, s.name);
    const HotaSequence h = hota_sequence(d);
    for (size_t a = 0; a < kHotaAlphas; ++a) {
      r.hota_tp[a] += h.tp[a];
      r.hota_fn[a] += h.fn[a];
      r.hota_fp[a] += h.fp[a];
      ass_a_sum[a] += h.ass_a[a] * h.tp[a];
      ass_re_sum[a] += h.ass_re[a] * h.tp[a];
      ass_pr_sum[a] += h.ass_pr[a] * h.tp[a];
      loc_a_sum[a] += h.loc_a[a] * h.tp[a];
    }
    const ClearSequence c = clear_sequence(d);
    clear.tp += c.tp;
    clear.fn += c.fn;
    clear.fp += c.fp;
    clear.idsw += c.idsw;
    clear.mt += c.mt;
    clear.pt += c.pt;
    clear.ml += c.ml;
    clear.frag += c.frag;
    clear.frames += c.frames;
    clear.motp_sum += c.motp_sum;
    const IdentitySequence i = identity_sequence(d);
    identity.idtp += i.idtp;
    identity.idfn += i.idfn;
    identity.idfp += i.idfp;
    r.dets += d.num_tracker_dets;
    r.gt_dets += d.num_gt_dets;
    r.ids += d.num_tracker_ids;
    r.gt_ids += d.num_gt_ids;
  }
  // HOTA combined: counts summed, association scores averaged weighted by TP, then the final fields.
  for (size_t a = 0; a < kHotaAlphas; ++a) {
    const double tp = r.hota_tp[a], fn = r.hota_fn[a], fp = r.hota_fp[a];
    r.ass_a[a] = ass_a_sum[a] / std::max(1.0, tp);
    r.ass_re[a] = ass_re_sum[a] / std::max(1.0, tp);
    r.ass_pr[a] = ass_pr_sum[a] / std::max(1.0, tp);
    r.loc_a[a] = std::max(1e-10, loc_a_sum[a]) / std::max(1e-10, tp);
    r.det_re[a] = tp / std::max(1.0, tp + fn);
    r.det_pr[a] = tp / std::max(1.0, tp + fp);
    r.det_a[a] = tp / std::max(1.0, tp + fn + fp);
    r.hota[a] = std::sqrt(r.det_a[a] * r.ass_a[a]);
    r.owta[a] = std::sqrt(r.det_re[a] * r.ass_a[a]);
  }
  r.hota0 = r.hota[0];
  r.loc_a0 = r.loc_a[0];
  r.hota_loc_a0 = r.hota0 * r.loc_a0;
  // CLEAR combined.
  r.clr_tp = clear.tp;
  r.clr_fn = clear.fn;
  r.clr_fp = clear.fp;
  r.idsw = clear.idsw;
  r.mt = clear.mt;
  r.pt = clear.pt;
  r.ml = clear.ml;
  r.frag = clear.frag;
  r.clr_frames = clear.frames;
  r.motp_sum = clear.motp_sum;
  const double tp = static_cast<double>(r.clr_tp), fn = static_cast<double>(r.clr_fn),
               fp = static_cast<double>(r.clr_fp), idsw = static_cast<double>(r.idsw);
  const double gt_ids = static_cast<double>(r.mt + r.ml + r.pt);
  r.mtr = static_cast<double>(r.mt) / std::max(1.0, gt_ids);
  r.mlr = static_cast<double>(r.ml) / std::max(1.0, gt_ids);
  r.ptr = static_cast<double>(r.pt) / std::max(1.0, gt_ids);
  r.clr_re = tp / std::max(1.0, tp + fn);
  r.clr_pr = tp / std::max(1.0, tp + fp);
  r.moda = (tp - fp) / std::max(1.0, tp + fn);
  r.mota = (tp - fp - idsw) / std::max(1.0, tp + fn);
  r.motp = r.motp_sum / std::max(1.0, tp);
  r.smota = (r.motp_sum - fp - idsw) / std::max(1.0, tp + fn);
  r.clr_f1 = tp / std::max(1.0, tp + 0.5 * fn + 0.5 * fp);
  r.fp_per_frame = fp / std::max(1.0, static_cast<double>(r.clr_frames));
  r.motal = (tp - fp - (r.idsw > 0 ? std::log10(idsw) : idsw)) / std::max(1.0, tp + fn);
  // Identity combined.
  r.idtp = identity.idtp;
  r.idfn = identity.idfn;
  r.idfp = identity.idfp;
  const double idtp = static_cast<double>(r.idtp), idfn = static_cast<double>(r.idfn),
               idfp = static_cast<double>(r.idfp);
  r.idr = idtp / std::max(1.0, idtp + idfn);
  r.idp = idtp / std::max(1.0, idtp + idfp);
  r.idf1 = idtp / std::max(1.0, idtp + 0.5 * idfp + 0.5 * idfn);
  return r;
}

}  // namespace voxeld::eval
