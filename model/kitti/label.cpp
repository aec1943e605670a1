#include "kitti/label.h"

#include <algorithm>
#include <cstdio>

#include "common/error.h"
#include "common/text.h"

namespace voxeld {

const std::vector<std::string>& kitti_class_names() {
  static const std::vector<std::string> kNames = {"Car",     "Van",  "Truck", "Pedestrian", "Person_sitting",
                                                  "Cyclist", "Tram", "Misc",  "DontCare"};
  return kNames;
}

std::vector<KittiObject> parse_labels(std::string_view content, const std::string& name, LabelFile kind) {
  static const char* kFields[16] = {"type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2",
                                    "h",    "w",         "l",        "x",     "y",  "z",  "ry", "score"};
  const auto& classes = kitti_class_names();
  std::vector<KittiObject> objects;
  const auto lines = text::split_lines(content);
  for (size_t i = 0; i < lines.size(); ++i) {
    const int line_no = static_cast<int>(i) + 1;
    const auto t = text::split_whitespace(lines[i]);
    if (t.empty()) continue;
    if (t.size() != 15 && t.size() != 16) {
      throw parse_error(name, line_no, "",
                        "expected 15 fields (label) or 16 (result with score), got " + std::to_string(t.size()));
    }
    if (kind == LabelFile::Results && t.size() != 16) {
      throw parse_error(name, line_no, "score", "a result line needs 16 fields (the 16th is the score), got 15");
    }
    KittiObject o;
    o.type = std::string(t[0]);
    if (std::find(classes.begin(), classes.end(), o.type) == classes.end()) {
      throw parse_error(name, line_no, "type",
                        "unknown class '" + o.type + "' (expected one of " + text::join(classes) + ")");
    }
    auto num = [&](int k) { return text::parse_double(t[static_cast<size_t>(k)], name, line_no, kFields[k]); };
    o.truncated = num(1);
    o.occluded = text::parse_int(t[2], name, line_no, kFields[2]);
    o.alpha = num(3);
    o.bbox = {num(4), num(5), num(6), num(7)};
    o.box.h = num(8);
    o.box.w = num(9);
    o.box.l = num(10);
    o.box.x = num(11);
    o.box.y = num(12);
    o.box.z = num(13);
    o.box.ry = num(14);
    if (t.size() == 16) o.score = num(15);
    objects.push_back(std::move(o));
  }
  return objects;
}

std::vector<KittiObject> read_labels(const std::string& path, LabelFile kind) {
  return parse_labels(text::read_file(path), path, kind);
}

namespace {

std::string format_objects(const std::vector<KittiObject>& objects, bool results) {
  std::string out;
  char line[512];
  for (const KittiObject& o : objects) {
    const CameraBox& b = o.box;
    if (results) {
      std::snprintf(line, sizeof(line), "%s %.2f %d %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f\n",
                    o.type.c_str(), o.truncated, o.occluded, o.alpha, o.bbox.x1, o.bbox.y1, o.bbox.x2, o.bbox.y2, b.h,
                    b.w, b.l, b.x, b.y, b.z, b.ry, o.score.value_or(1.0));
    } else {
      std::snprintf(line, sizeof(line), "%s %.2f %d %.2f %.2f %.2f %.2f %.2f %.2f %.2f %.2f %.2f %.2f %.2f %.2f\n",
                    o.type.c_str(), o.truncated, o.occluded, o.alpha, o.bbox.x1, o.bbox.y1, o.bbox.x2, o.bbox.y2, b.h,
                    b.w, b.l, b.x, b.y, b.z, b.ry);
    }
    out += line;
  }
  return out;
}

}  // namespace

std::string format_labels(const std::vector<KittiObject>& objects) {
  return format_objects(objects, false);
}
std::string format_results(const std::vector<KittiObject>& objects) {
  return format_objects(objects, true);
}

void write_labels(const std::string& path, const std::vector<KittiObject>& objects) {
  text::write_file_atomic(path, format_labels(objects));
}
void write_results(const std::string& path, const std::vector<KittiObject>& objects) {
  text::write_file_atomic(path, format_results(objects));
}

}  // namespace voxeld
