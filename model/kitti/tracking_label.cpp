#include "kitti/tracking_label.h"

#include <array>
#include <cstdio>

#include "common/error.h"
#include "common/text.h"

namespace voxeld {

namespace {

// The whitespace-separated fields of a line into `fields` (at most its size: one more means too many); their count.
size_t split_fields(std::string_view line, std::array<std::string_view, 19>& fields) {
  size_t n = 0, i = 0;
  while (i < line.size() && n < fields.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    const size_t start = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t') ++i;
    if (i > start) fields[n++] = line.substr(start, i - start);
  }
  return n;
}

}  // namespace

std::vector<TrackedObject> parse_tracking_file(std::string_view content, const std::string& name) {
  std::vector<TrackedObject> out;
  const std::vector<std::string_view> lines = text::split_lines(content);
  out.reserve(lines.size());
  std::array<std::string_view, 19> f;
  int line_number = 0;
  for (std::string_view line : lines) {
    ++line_number;
    const size_t count = split_fields(line, f);
    if (count == 0) continue;
    if (count != 17 && count != 18)
      throw parse_error(name, line_number, "line",
                        (count > 18 ? std::string("more than 18") : std::to_string(count)) +
                            " fields, expected 17 (labels) or 18 (results with a score)");
    const auto number = [&](size_t i, const char* field) { return text::parse_double(f[i], name, line_number, field); };
    TrackedObject& t = out.emplace_back();
    // The devkit reads the integer fields through float ("1.0" is 1).
    t.frame = static_cast<int>(number(0, "frame"));
    t.track_id = static_cast<int>(number(1, "track_id"));
    if (t.frame < 0) throw parse_error(name, line_number, "frame", "must be >= 0");
    KittiObject& o = t.object;
    o.type = std::string(f[2]);
    o.truncated = number(3, "truncated");
    o.occluded = static_cast<int>(number(4, "occluded"));
    o.alpha = number(5, "alpha");
    o.bbox = {number(6, "x1"), number(7, "y1"), number(8, "x2"), number(9, "y2")};
    o.box.h = number(10, "h");
    o.box.w = number(11, "w");
    o.box.l = number(12, "l");
    o.box.x = number(13, "x");
    o.box.y = number(14, "y");
    o.box.z = number(15, "z");
    o.box.ry = number(16, "ry");
    if (count == 18) o.score = number(17, "score");
  }
  return out;
}

std::vector<TrackedObject> read_tracking_file(const std::string& path) {
  const text::MappedFile file(path);
  return parse_tracking_file(file.view(), path);
}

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
