#include "kitti/calib.h"

#include <Eigen/LU>
#include <cstdio>
#include <map>

#include "common/error.h"
#include "common/text.h"

namespace voxeld {

namespace {

struct MatrixSpec {
  const char* key;
  int values;
};

// Every matrix of a KITTI object calibration file; all are required.
constexpr MatrixSpec kMatrices[] = {
    {"P0", 12}, {"P1", 12}, {"P2", 12}, {"P3", 12}, {"R0_rect", 9}, {"Tr_velo_to_cam", 12}, {"Tr_imu_to_velo", 12}};

Eigen::Matrix4d to_homogeneous(const Eigen::Matrix<double, 3, 4>& m) {
  Eigen::Matrix4d h = Eigen::Matrix4d::Identity();
  h.topRows<3>() = m;
  return h;
}

}  // namespace

void Calibration::finalize() {
  Eigen::Matrix4d r0 = Eigen::Matrix4d::Identity();
  r0.topLeftCorner<3, 3>() = R0_rect;
  lidar_to_rect = r0 * to_homogeneous(Tr_velo_to_cam);
  rect_to_lidar = lidar_to_rect.inverse();
}

Eigen::Vector3d Calibration::lidar_to_camera(const Eigen::Vector3d& p) const {
  return lidar_to_rect.topLeftCorner<3, 3>() * p + lidar_to_rect.topRightCorner<3, 1>();
}

Eigen::Vector3d Calibration::camera_to_lidar(const Eigen::Vector3d& p) const {
  return rect_to_lidar.topLeftCorner<3, 3>() * p + rect_to_lidar.topRightCorner<3, 1>();
}

Eigen::Vector2d Calibration::camera_to_image(const Eigen::Vector3d& p) const {
  const Eigen::Vector3d uvw = P[2].leftCols<3>() * p + P[2].col(3);
  return {uvw.x() / uvw.z(), uvw.y() / uvw.z()};
}

Calibration parse_calibration(std::string_view content, const std::string& name) {
  std::map<std::string, std::vector<double>> found;
  const auto lines = text::split_lines(content);
  for (size_t i = 0; i < lines.size(); ++i) {
    const int line_no = static_cast<int>(i) + 1;
    const auto tokens = text::split_whitespace(lines[i]);
    if (tokens.empty()) continue;
    std::string key(tokens[0]);
    // KITTI's tracking benchmark names three of them its own way, without the colon.
    static const std::map<std::string, std::string> kTrackingNames = {
        {"R_rect", "R0_rect"}, {"Tr_velo_cam", "Tr_velo_to_cam"}, {"Tr_imu_velo", "Tr_imu_to_velo"}};
    const std::string bare = !key.empty() && key.back() == ':' ? key.substr(0, key.size() - 1) : key;
    const auto tracking = kTrackingNames.find(bare);
    if (tracking != kTrackingNames.end()) {
      key = tracking->second + ":";
    } else if (key.empty() || key.back() != ':') {
      throw parse_error(name, line_no, key, "expected 'NAME: values...'");
    }
    key.pop_back();
    const MatrixSpec* spec = nullptr;
    for (const MatrixSpec& s : kMatrices) {
      if (key == s.key) spec = &s;
    }
    if (spec == nullptr) continue;  // other keys (e.g. raw-data extras) are allowed and ignored
    if (found.count(key)) throw parse_error(name, line_no, key, "appears twice");
    const int count = static_cast<int>(tokens.size()) - 1;
    if (count != spec->values) {
      throw parse_error(name, line_no, key,
                        "expected " + std::to_string(spec->values) + " values, got " + std::to_string(count));
    }
    std::vector<double> values;
    for (int v = 0; v < count; ++v) {
      values.push_back(
          text::parse_double(tokens[static_cast<size_t>(v) + 1], name, line_no, key + "[" + std::to_string(v) + "]"));
    }
    found[key] = std::move(values);
  }
  for (const MatrixSpec& s : kMatrices) {
    if (!found.count(s.key)) throw parse_error(name, 0, s.key, "matrix missing from the calibration file");
  }
  auto to_3x4 = [&](const char* key) {
    const auto& v = found[key];
    Eigen::Matrix<double, 3, 4> m;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) m(r, c) = v[static_cast<size_t>(r * 4 + c)];
    return m;
  };
  Calibration calib;
  for (int i = 0; i < 4; ++i) calib.P[i] = to_3x4(kMatrices[i].key);
  const auto& r0 = found["R0_rect"];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) calib.R0_rect(r, c) = r0[static_cast<size_t>(r * 3 + c)];
  calib.Tr_velo_to_cam = to_3x4("Tr_velo_to_cam");
  calib.Tr_imu_to_velo = to_3x4("Tr_imu_to_velo");
  if (std::abs(calib.R0_rect.determinant()) < 1e-9) throw parse_error(name, 0, "R0_rect", "matrix is singular");
  calib.finalize();
  return calib;
}

Calibration read_calibration(const std::string& path) {
  return parse_calibration(text::read_file(path), path);
}

std::string format_calibration(const Calibration& calib) {
  std::string out;
  char buffer[32];
  auto append_row_major = [&](const char* key, const double* values, int rows, int cols) {
    out += key;
    out += ":";
    for (int r = 0; r < rows; ++r)
      for (int c = 0; c < cols; ++c) {
        std::snprintf(buffer, sizeof(buffer), " %.12e", values[c * rows + r]);  // Eigen is column-major
        out += buffer;
      }
    out += "\n";
  };
  for (int i = 0; i < 4; ++i) append_row_major(kMatrices[i].key, calib.P[i].data(), 3, 4);
  append_row_major("R0_rect", calib.R0_rect.data(), 3, 3);
  append_row_major("Tr_velo_to_cam", calib.Tr_velo_to_cam.data(), 3, 4);
  append_row_major("Tr_imu_to_velo", calib.Tr_imu_to_velo.data(), 3, 4);
  return out;
}

}  // namespace voxeld
