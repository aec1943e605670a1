#include "kitti/tracking_label.h"

#include <cstdio>

#include "common/error.h"
#include "common/text.h"

namespace voxeld {

std::string format_tracking_results(const std::vector<TrackedObject>& objects) {
  std::string out;
  char line[512];
  for (const TrackedObject& t : objects) {
    const KittiObject& o = t.object;
    int n = std::snprintf(
        line, sizeof(line), "%d %d %s %d %d %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f", t.frame,
        t.track_id, o.type.c_str(), static_cast<int>(o.truncated), o.occluded, o.alpha, o.bbox.x1, o.bbox.y1, o.bbox.x2,
        o.bbox.y2, o.box.h, o.box.w, o.box.l, o.box.x, o.box.y, o.box.z, o.box.ry);
    if (o.score) n += std::snprintf(line + n, sizeof(line) - static_cast<size_t>(n), " %.4f", *o.score);
    out.append(line, static_cast<size_t>(n));
    out += '\n';
  }
  return out;
}

void write_tracking_results(const std::string& path, const std::vector<TrackedObject>& objects) {
  text::write_file_atomic(path, format_tracking_results(objects));
}

std::vector<SeqmapEntry> read_seqmap(const std::string& path) {
  std::vector<SeqmapEntry> out;
  int line_number = 0;
  const std::string content = text::read_file(path);  // the lines below are views into it
  for (std::string_view line : text::split_lines(content)) {
    ++line_number;
    if (text::trim(line).empty()) continue;
    const std::vector<std::string_view> f = text::split_whitespace(line);
    if (f.size() != 4)
      throw parse_error(path, line_number, "line",
                        "expected 'SEQUENCE empty FIRST LAST', got " + std::to_string(f.size()) + " fields");
    SeqmapEntry e;
    const int number = text::parse_int(f[0], path, line_number, "sequence");
    char name[16];
    std::snprintf(name, sizeof(name), "%04d", number);
    e.sequence = name;
    e.first = text::parse_int(f[2], path, line_number, "first");
    e.last = text::parse_int(f[3], path, line_number, "last");
    if (e.first < 0 || e.last < e.first) throw parse_error(path, line_number, "last", "must be >= first >= 0");
    out.push_back(e);
  }
  if (out.empty()) throw parse_error(path, 0, "seqmap", "no sequences");
  return out;
}

}  // namespace voxeld
