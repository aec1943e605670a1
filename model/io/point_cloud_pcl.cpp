// The only translation unit that includes PCL: its headers are heavy, so they stay here.
#include <pcl/PCLPointCloud2.h>
#include <pcl/conversions.h>
#include <pcl/io/pcd_io.h>
#include <pcl/io/ply_io.h>
#include <sys/stat.h>

#include <algorithm>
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

// Copies x, y, z and, where present, intensity out of PCL's generic cloud, whatever the field types are.
PointCloud from_blob(const pcl::PCLPointCloud2& blob, const std::string& path) {
  auto has_field = [&](const char* name) {
    return std::any_of(blob.fields.begin(), blob.fields.end(),
                       [&](const pcl::PCLPointField& f) { return f.name == name; });
  };
  for (const char* axis : {"x", "y", "z"}) {
    if (!has_field(axis)) throw parse_error(path, 0, axis, "the point cloud has no such field");
  }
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

// PCL 1.13's PCDReader dereferences garbage on a malformed header (it crashed on a text file in our tests), so the
// header is checked here first: the keys PCL relies on, with consistent field counts.
void check_pcd_header(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::map<std::string, std::vector<std::string>> keys;
  std::string line;
  int line_no = 0;
  while (std::getline(in, line) && line_no < 64) {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty() || line[0] == '#') continue;
    const auto tokens = text::split_whitespace(line);
    if (tokens.empty()) continue;
    const std::string key(tokens[0]);
    static const char* kKnown[] = {"VERSION", "FIELDS", "SIZE",      "TYPE",   "COUNT",
                                   "WIDTH",   "HEIGHT", "VIEWPOINT", "POINTS", "DATA"};
    if (std::find(std::begin(kKnown), std::end(kKnown), key) == std::end(kKnown)) {
      throw parse_error(path, line_no, key, "not a PCD header keyword");
    }
    std::vector<std::string> values;
    for (size_t i = 1; i < tokens.size(); ++i) values.emplace_back(tokens[i]);
    if (values.empty()) throw parse_error(path, line_no, key, "no value");
    keys[key] = values;
    if (key == "DATA") break;
  }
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
}

}  // namespace

PointCloud read_pcd(const std::string& path) {
  require_file(path);
  check_pcd_header(path);
  pcl::PCLPointCloud2 blob;
  pcl::PCDReader reader;
  if (reader.read(path, blob) < 0) throw parse_error(path, 0, "", "not a readable PCD file");
  return from_blob(blob, path);
}

PointCloud read_ply(const std::string& path) {
  require_file(path);
  pcl::PCLPointCloud2 blob;
  pcl::PLYReader reader;
  if (reader.read(path, blob) < 0) throw parse_error(path, 0, "", "not a readable PLY file");
  return from_blob(blob, path);
}

}  // namespace voxeld
