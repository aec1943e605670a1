// The only translation unit that includes PCL: its headers are heavy, so they stay here.
#include <pcl/PCLPointCloud2.h>
#include <pcl/conversions.h>
#include <pcl/io/pcd_io.h>
#include <pcl/io/ply_io.h>
#include <sys/stat.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>

#include "common/error.h"
#include "common/text.h"
#include "io/point_cloud.h"

namespace voxeld {

namespace {

void require_file(const std::string& path) {
  struct stat info {};
  if (stat(path.c_str(), &info) != 0) throw not_found(path + ": no such file");
  if (!S_ISREG(info.st_mode)) throw invalid_input(path + ": not a regular file");
}

// Copies x, y, z and, where present, intensity out of PCL's generic cloud. PCL's conversion maps only float32
// fields of count 1 and reads past its rows where the blob's sizes disagree (found by tests/fuzz/pcd_fuzz.cpp),
// so both are checked first.
PointCloud from_blob(const pcl::PCLPointCloud2& blob, const std::string& path) {
  auto field = [&](const char* name) -> const pcl::PCLPointField* {
    const auto it = std::find_if(blob.fields.begin(), blob.fields.end(),
                                 [&](const pcl::PCLPointField& f) { return f.name == name; });
    return it == blob.fields.end() ? nullptr : &*it;
  };
  auto has_field = [&](const char* name) { return field(name) != nullptr; };
  for (const char* axis : {"x", "y", "z"}) {
    if (!has_field(axis)) throw parse_error(path, 0, axis, "the point cloud has no such field");
  }
  for (const char* name : {"x", "y", "z", "intensity"}) {
    const pcl::PCLPointField* f = field(name);
    if (f != nullptr && (f->datatype != pcl::PCLPointField::FLOAT32 || f->count != 1))
      throw parse_error(path, 0, name,
                        "voxeld reads x, y, z and intensity as single float32 values (this field: PCL type " +
                            std::to_string(static_cast<int>(f->datatype)) + ", count " + std::to_string(f->count) +
                            ")");
  }
  for (const pcl::PCLPointField& f : blob.fields)
    if (static_cast<uint64_t>(f.offset) + 4ull * std::max<uint64_t>(f.count, 1) > blob.point_step &&
        f.datatype == pcl::PCLPointField::FLOAT32)
      throw parse_error(path, 0, f.name, "lies outside the point's record");
  const uint64_t rows = static_cast<uint64_t>(blob.width) * blob.height;
  if (rows * blob.point_step > blob.data.size() || (rows > 0 && blob.row_step < blob.width * blob.point_step))
    throw parse_error(path, 0, "", "the points' data is shorter than its header says");
  if (rows == 0) return PointCloud(0, 4);  // PCL's conversion indexes element 0 of an empty cloud
  PointCloud cloud;
  if (has_field("intensity")) {
    pcl::PointCloud<pcl::PointXYZI> points;
    pcl::fromPCLPointCloud2(blob, points);
    cloud.resize(static_cast<Eigen::Index>(points.size()), 4);
    for (size_t i = 0; i < points.size(); ++i) {
      cloud.row(static_cast<Eigen::Index>(i)) << points[i].x, points[i].y, points[i].z, points[i].intensity;
    }
  } else {
    pcl::PointCloud<pcl::PointXYZ> points;
    pcl::fromPCLPointCloud2(blob, points);
    cloud.resize(static_cast<Eigen::Index>(points.size()), 4);
    for (size_t i = 0; i < points.size(); ++i) {
      cloud.row(static_cast<Eigen::Index>(i)) << points[i].x, points[i].y, points[i].z, 0.0f;
    }
  }
  check_finite(cloud, path);
  return cloud;
}

long parse_count(const std::string& value, const std::string& path, int line, const std::string& field) {
  long n = 0;
  const auto [end, ec] = std::from_chars(value.data(), value.data() + value.size(), n);
  if (ec != std::errc() || end != value.data() + value.size() || n < 0)
    throw parse_error(path, line, field, "'" + value + "' is not a count");
  return n;
}

// A byte count as digits; a claim past 2^63 bytes too (converting it to an integer type would be undefined).
std::string whole_number(double bytes) {
  char out[64];
  std::snprintf(out, sizeof(out), "%.0f", bytes);
  return out;
}

// The bytes a cloud's data section must hold at least for `points` points: binary data `bytes_per_point` a point;
// ASCII at least one character and a separator a value.
void check_claimed_size(const std::string& path, const std::string& field, long points, double min_bytes,
                        double data_bytes) {
  if (min_bytes > data_bytes) {
    throw parse_error(path, 0, field,
                      "claims " + std::to_string(points) + " points, which need at least " + whole_number(min_bytes) +
                          " bytes, but the file holds " + whole_number(data_bytes) + " after its header");
  }
}

double file_size(const std::string& path) {
  struct stat info {};
  if (stat(path.c_str(), &info) != 0) throw not_found(path + ": no such file");
  return static_cast<double>(info.st_size);
}

// PCL's PCD reader goes on reading lines past DATA, into the data, and takes one whose first word starts with a
// header keyword for a header line: a "COLUMNS" line in binary data made it read freed memory, an ASCII line
// " FIELDS.3" allocate 100 TB (found by tests/fuzz/pcd_fuzz.cpp; the inputs are in tests/fuzz/regressions/pcd).
// Such a file never reaches PCL. `in` stands at the first byte of the data, `offset` bytes into the file.
void check_no_header_lines_in_data(std::istream& in, const std::string& path, std::streamoff offset) {
  static const char* kKeywords[] = {"VERSION", "FIELDS", "COLUMNS",   "SIZE",   "TYPE", "COUNT",
                                    "WIDTH",   "HEIGHT", "VIEWPOINT", "POINTS", "DATA"};
  for (std::string line; std::getline(in, line); offset += static_cast<std::streamoff>(line.size()) + 1) {
    const size_t word = line.find_first_not_of(" \t\r");  // PCL splits the line on blanks
    if (word == std::string::npos) continue;
    for (const char* keyword : kKeywords) {
      if (line.compare(word, std::strlen(keyword), keyword) == 0)
        throw parse_error(path, 0, keyword,
                          "the data holds a line that starts with this header keyword at byte " +
                              std::to_string(offset) + " (PCL would read it as the header)");
    }
  }
}

// PCL 1.13's PCDReader dereferences garbage on a malformed header (it crashed on a text file in our tests), and
// allocates whatever POINTS claims, so the header is checked here first: the keys PCL relies on, consistent field
// counts, and a point count the file's bytes can hold. Returns the point count.
long check_pcd_header(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::map<std::string, std::vector<std::string>> keys;
  std::map<std::string, int> key_line;
  std::string line;
  int line_no = 0;
  while (std::getline(in, line) && line_no < 64) {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (!line.empty() && line[0] == '#') continue;
    // PCL's reader crashed on a blank first line (found by tests/fuzz/pcd_fuzz.cpp): every header line is a
    // keyword at its start.
    if (line.empty() || std::isspace(static_cast<unsigned char>(line[0])))
      throw parse_error(path, line_no, "", "a PCD header line starts with a keyword, not a blank");
    const auto tokens = text::split_whitespace(line);
    const std::string key(tokens[0]);
    static const char* kKnown[] = {"VERSION", "FIELDS", "SIZE",      "TYPE",   "COUNT",
                                   "WIDTH",   "HEIGHT", "VIEWPOINT", "POINTS", "DATA"};
    if (std::find(std::begin(kKnown), std::end(kKnown), key) == std::end(kKnown)) {
      throw parse_error(path, line_no, key, "not a PCD header keyword");
    }
    std::vector<std::string> values;
    for (size_t i = 1; i < tokens.size(); ++i) values.emplace_back(tokens[i]);
    if (values.empty()) throw parse_error(path, line_no, key, "no value");
    // PCL and this check must read the same header: no keyword twice, one value where one is meant.
    if (keys.count(key)) throw parse_error(path, line_no, key, "listed twice in the PCD header");
    const bool single = key == "VERSION" || key == "WIDTH" || key == "HEIGHT" || key == "POINTS" || key == "DATA";
    if (single && values.size() != 1) throw parse_error(path, line_no, key, "takes one value");
    if (key == "VIEWPOINT" && values.size() != 7) throw parse_error(path, line_no, key, "takes seven values");
    keys[key] = values;
    key_line[key] = line_no;
    if (key == "DATA") break;
  }
  // tellg is -1 where the DATA line ran to the end of the file (no data then).
  const std::streamoff header_end = in ? static_cast<std::streamoff>(in.tellg()) : -1;
  const double header_bytes = header_end >= 0 ? static_cast<double>(header_end) : file_size(path);
  for (const char* required : {"FIELDS", "SIZE", "TYPE", "WIDTH", "POINTS", "DATA"}) {
    if (!keys.count(required)) throw parse_error(path, 0, required, "missing from the PCD header");
  }
  const size_t fields = keys["FIELDS"].size();
  for (const char* per_field : {"SIZE", "TYPE", "COUNT"}) {
    if (keys.count(per_field) && keys[per_field].size() != fields) {
      throw parse_error(
          path, 0, per_field,
          "has " + std::to_string(keys[per_field].size()) + " entries for " + std::to_string(fields) + " fields");
    }
  }
  const std::string& data = keys["DATA"][0];
  if (data != "ascii" && data != "binary" && data != "binary_compressed") {
    throw parse_error(path, 0, "DATA", "'" + data + "' is not ascii, binary or binary_compressed");
  }
  const long points = parse_count(keys["POINTS"][0], path, key_line["POINTS"], "POINTS");
  const long width = parse_count(keys["WIDTH"][0], path, key_line["WIDTH"], "WIDTH");
  const long height = keys.count("HEIGHT") ? parse_count(keys["HEIGHT"][0], path, key_line["HEIGHT"], "HEIGHT") : 1;
  if (static_cast<double>(width) * static_cast<double>(height) != static_cast<double>(points)) {
    throw parse_error(
        path, key_line["POINTS"], "POINTS",
        std::to_string(points) + " is not WIDTH x HEIGHT = " + std::to_string(width) + " x " + std::to_string(height));
  }
  double bytes_per_point = 0, values_per_point = 0;
  for (size_t i = 0; i < fields; ++i) {
    const long size = parse_count(keys["SIZE"][i], path, key_line["SIZE"], "SIZE");
    if (size != 1 && size != 2 && size != 4 && size != 8)
      throw parse_error(path, key_line["SIZE"], "SIZE", "'" + keys["SIZE"][i] + "' is not 1, 2, 4 or 8 bytes");
    const long count = keys.count("COUNT") ? parse_count(keys["COUNT"][i], path, key_line["COUNT"], "COUNT") : 1;
    if (count < 1 || count > 1 << 20) throw parse_error(path, key_line["COUNT"], "COUNT", "out of range");
    bytes_per_point += static_cast<double>(size * count);
    values_per_point += static_cast<double>(count);
  }
  const double data_bytes = file_size(path) - header_bytes;
  if (header_end >= 0) check_no_header_lines_in_data(in, path, header_end);
  const double n = static_cast<double>(points);
  if (data == "binary") check_claimed_size(path, "POINTS", points, n * bytes_per_point, data_bytes);
  if (data == "ascii") check_claimed_size(path, "POINTS", points, n * values_per_point * 2 - 1, data_bytes);
  // LZF expands at most about 100 times; the 8-byte sizes header comes first.
  if (data == "binary_compressed")
    check_claimed_size(path, "POINTS", points, n * bytes_per_point / 128, std::max(0.0, data_bytes - 8));
  return points;
}

// PLY: the header's elements and their properties, checked against the bytes the file holds. Returns the vertex
// count.
long check_ply_header(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::string line;
  int line_no = 0;
  if (!std::getline(in, line) || (line != "ply" && line != "ply\r"))
    throw parse_error(path, 1, "", "not a readable PLY file (no 'ply' line)");
  ++line_no;
  static const std::map<std::string, double> kSizes = {{"char", 1},  {"int8", 1},    {"uchar", 1},  {"uint8", 1},
                                                       {"short", 2}, {"int16", 2},   {"ushort", 2}, {"uint16", 2},
                                                       {"int", 4},   {"int32", 4},   {"uint", 4},   {"uint32", 4},
                                                       {"float", 4}, {"float32", 4}, {"double", 8}, {"float64", 8}};
  std::string format;
  double min_bytes = 0, element_bytes = 0, element_count = 0, ascii_values = 0;
  long vertices = -1;
  bool ended = false;
  std::string element_name;
  int element_line = 0;
  auto close_element = [&] {
    // PCL's parser reads a property-less element's entries one at a time from nothing: 10^17 of them hung it
    // (found by tests/fuzz/ply_fuzz.cpp).
    if (element_count > 0 && ascii_values == 0)
      throw parse_error(path, element_line, "element", "'" + element_name + "' has entries but no properties");
    min_bytes += element_count * (format == "ascii" ? std::max(1.0, ascii_values) * 2 : element_bytes);
  };
  while (std::getline(in, line) && line_no < 4096) {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const auto tokens = text::split_whitespace(line);
    if (tokens.empty()) continue;
    const std::string key(tokens[0]);
    if (key == "comment" || key == "obj_info") continue;
    if (key == "end_header") {
      ended = true;
      break;
    }
    if (key == "format") {
      if (tokens.size() < 2) throw parse_error(path, line_no, "format", "no value");
      format = std::string(tokens[1]);
      if (format != "ascii" && format != "binary_little_endian" && format != "binary_big_endian")
        throw parse_error(path, line_no, "format", "'" + format + "' is not ascii or binary");
    } else if (key == "element") {
      if (tokens.size() != 3) throw parse_error(path, line_no, "element", "expected 'element NAME COUNT'");
      if (element_line > 0) close_element();
      element_name = std::string(tokens[1]);
      element_line = line_no;
      element_count = static_cast<double>(parse_count(std::string(tokens[2]), path, line_no, "element"));
      element_bytes = 0;
      ascii_values = 0;
      if (tokens[1] == "vertex") vertices = static_cast<long>(element_count);
    } else if (key == "property") {
      const bool list = tokens.size() >= 2 && tokens[1] == "list";
      if (tokens.size() != (list ? 5u : 3u)) throw parse_error(path, line_no, "property", "malformed");
      const auto type = kSizes.find(std::string(tokens[list ? 2 : 1]));
      if (type == kSizes.end())
        throw parse_error(path, line_no, "property", "unknown type '" + std::string(tokens[list ? 2 : 1]) + "'");
      element_bytes += type->second;  // a list holds at least its count
      ascii_values += 1;
    } else {
      throw parse_error(path, line_no, key, "not a PLY header keyword");
    }
  }
  if (!ended) throw parse_error(path, 0, "end_header", "missing from the PLY header");
  if (format.empty()) throw parse_error(path, 0, "format", "missing from the PLY header");
  if (vertices < 0) throw parse_error(path, 0, "vertex", "the PLY file has no vertex element");
  if (element_line > 0) close_element();
  const double data_bytes = file_size(path) - static_cast<double>(in.tellg());
  check_claimed_size(path, "element vertex", vertices, format == "ascii" ? min_bytes - 1 : min_bytes, data_bytes);
  return vertices;
}
}  // namespace

PointCloud read_pcd(const std::string& path, long max_points) {
  require_file(path);
  check_point_limit(check_pcd_header(path), max_points, path);
  pcl::PCLPointCloud2 blob;
  pcl::PCDReader reader;
  if (reader.read(path, blob) < 0) throw parse_error(path, 0, "", "not a readable PCD file");
  return from_blob(blob, path);
}

PointCloud read_ply(const std::string& path, long max_points) {
  require_file(path);
  check_point_limit(check_ply_header(path), max_points, path);
  pcl::PCLPointCloud2 blob;
  pcl::PLYReader reader;
  if (reader.read(path, blob) < 0) throw parse_error(path, 0, "", "not a readable PLY file");
  return from_blob(blob, path);
}

}  // namespace voxeld
