#include "kitti/calib.h"

#include <gtest/gtest.h>

#include "common/error.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

// KITTI training/calib/000000.txt's matrices.
const char* kCalib =
    "P0: 7.070493e+02 0 6.040814e+02 0 0 7.070493e+02 1.805066e+02 0 0 0 1 0\n"
    "P1: 7.070493e+02 0 6.040814e+02 -3.797842e+02 0 7.070493e+02 1.805066e+02 0 0 0 1 0\n"
    "P2: 7.070493e+02 0 6.040814e+02 4.575831e+01 0 7.070493e+02 1.805066e+02 -3.454157e-01 0 0 1 4.981016e-03\n"
    "P3: 7.070493e+02 0 6.040814e+02 -3.341081e+02 0 7.070493e+02 1.805066e+02 2.330660e+00 0 0 1 3.201153e-03\n"
    "R0_rect: 9.999128e-01 1.009263e-02 -8.511932e-03 -1.012729e-02 9.999406e-01 -4.037671e-03 8.470675e-03 "
    "4.123522e-03 9.999556e-01\n"
    "Tr_velo_to_cam: 6.927964e-03 -9.999722e-01 -2.757829e-03 -2.457729e-02 -1.162982e-03 2.749836e-03 -9.999955e-01 "
    "-6.127237e-02 9.999753e-01 6.931141e-03 -1.143899e-03 -3.321029e-01\n"
    "Tr_imu_to_velo: 9.999976e-01 7.553071e-04 -2.035826e-03 -8.086759e-01 -7.854027e-04 9.998898e-01 -1.482298e-02 "
    "3.195559e-01 2.024406e-03 1.482454e-02 9.998881e-01 -7.997231e-01\n\n";

std::string replace_line(const std::string& content, const std::string& key, const std::string& line) {
  std::string out;
  size_t start = 0;
  while (start < content.size()) {
    size_t end = content.find('\n', start);
    std::string current = content.substr(start, end - start);
    if (current.rfind(key + ":", 0) == 0) {
      if (!line.empty()) out += line + "\n";
    } else {
      out += current + "\n";
    }
    start = end + 1;
  }
  return out;
}

TEST(Calibration, ParsesAllMatrices) {
  const Calibration c = parse_calibration(kCalib, "calib.txt");
  EXPECT_DOUBLE_EQ(c.P[2](0, 0), 707.0493);
  EXPECT_DOUBLE_EQ(c.P[2](0, 3), 45.75831);
  EXPECT_DOUBLE_EQ(c.P[1](0, 3), -379.7842);
  EXPECT_DOUBLE_EQ(c.R0_rect(0, 1), 1.009263e-02);
  EXPECT_DOUBLE_EQ(c.Tr_velo_to_cam(2, 3), -3.321029e-01);
  EXPECT_DOUBLE_EQ(c.Tr_imu_to_velo(0, 3), -8.086759e-01);
}

// KITTI's tracking benchmark writes R_rect, Tr_velo_cam and Tr_imu_velo, without colons: the same matrices.
TEST(Calibration, ReadsTheTrackingBenchmarksNames) {
  std::string tracking = kCalib;
  for (const auto& [from, to] : std::vector<std::pair<std::string, std::string>>{
           {"R0_rect:", "R_rect"}, {"Tr_velo_to_cam:", "Tr_velo_cam"}, {"Tr_imu_to_velo:", "Tr_imu_velo"}})
    tracking.replace(tracking.find(from), from.size(), to);
  const Calibration a = parse_calibration(kCalib, "object.txt"), b = parse_calibration(tracking, "tracking.txt");
  EXPECT_EQ(a.lidar_to_rect, b.lidar_to_rect);
  EXPECT_EQ(a.Tr_imu_to_velo, b.Tr_imu_to_velo);
  // Other keys still need their colon.
  EXPECT_THROW(parse_calibration(replace_line(kCalib, "P0", "P0 1 2 3"), "bad.txt"), Error);
}

TEST(Calibration, LidarCameraRoundTripAndAxes) {
  const Calibration c = parse_calibration(kCalib, "calib.txt");
  const Eigen::Vector3d p(12.5, -3.25, -0.8);
  const Eigen::Vector3d cam = c.lidar_to_camera(p);
  EXPECT_LT((c.camera_to_lidar(cam) - p).norm(), 1e-12);
  // LiDAR forward is camera depth, LiDAR left is camera -x, LiDAR up is camera -y (within the mounting offsets).
  EXPECT_NEAR(cam.z(), p.x(), 0.5);
  EXPECT_NEAR(cam.x(), -p.y(), 0.5);
  EXPECT_NEAR(cam.y(), -p.z(), 0.5);
  // A point on the optical axis projects to the principal point (plus the P2 offset).
  const Eigen::Vector2d uv = c.camera_to_image({0, 0, 20});
  EXPECT_NEAR(uv.x(), (604.0814 * 20 + 45.75831) / (20 + 4.981016e-03), 1e-9);
  EXPECT_NEAR(uv.y(), (180.5066 * 20 - 3.454157e-01) / (20 + 4.981016e-03), 1e-9);
}

TEST(Calibration, FormatParsesBack) {
  const Calibration c = parse_calibration(kCalib, "calib.txt");
  const Calibration back = parse_calibration(format_calibration(c), "formatted");
  EXPECT_LT((back.lidar_to_rect - c.lidar_to_rect).norm(), 1e-12);
  EXPECT_LT((back.P[3] - c.P[3]).norm(), 1e-9);
}

TEST(Calibration, MissingMatrixIsNamed) {
  EXPECT_VOXELD_ERROR(parse_calibration(replace_line(kCalib, "Tr_velo_to_cam", ""), "000123.txt"), "000123.txt",
                      "Tr_velo_to_cam", "matrix missing");
  EXPECT_VOXELD_ERROR(parse_calibration(replace_line(kCalib, "P2", ""), "c.txt"), "field P2", "matrix missing");
}

TEST(Calibration, WrongCountAndNonNumericNameLineAndField) {
  EXPECT_VOXELD_ERROR(parse_calibration(replace_line(kCalib, "R0_rect", "R0_rect: 1 0 0 0 1 0 0 0"), "c.txt"),
                      "c.txt:5", "field R0_rect", "expected 9 values, got 8");
  EXPECT_VOXELD_ERROR(parse_calibration(replace_line(kCalib, "P0", "P0: 1 0 0 0 0 1 0 0 0 0 x1 0"), "c.txt"), "c.txt:1",
                      "field P0[10]", "'x1' is not a number");
  EXPECT_VOXELD_ERROR(parse_calibration(std::string(kCalib) + "garbage line\n", "c.txt"), "c.txt:9",
                      "expected 'NAME: values...'");
  EXPECT_VOXELD_ERROR(parse_calibration(std::string(kCalib) + "P2: 1 2 3 4 5 6 7 8 9 10 11 12\n", "c.txt"), "c.txt:9",
                      "appears twice");
}

TEST(Calibration, MissingFileNamesIt) {
  EXPECT_VOXELD_ERROR(read_calibration("/nonexistent/calib/000000.txt"), "/nonexistent/calib/000000.txt",
                      "no such file");
}

}  // namespace
}  // namespace voxeld
