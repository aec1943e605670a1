#include "io/point_cloud.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "common/error.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

PointCloud sample_cloud() {
  PointCloud cloud(3, 4);
  cloud << 1.0f, 2.0f, 3.0f, 0.5f,  //
      -4.0f, 5.5f, -1.25f, 0.0f,    //
      70.0f, -39.0f, 0.75f, 0.99f;
  return cloud;
}

TEST(PointCloud, BinRoundTripThroughFileAndBuffer) {
  testing::TempDir dir;
  const PointCloud cloud = sample_cloud();
  write_kitti_bin(dir.file("a.bin"), cloud);
  EXPECT_EQ(std::filesystem::file_size(dir.file("a.bin")), 48u);
  const PointCloud back = read_kitti_bin(dir.file("a.bin"));
  EXPECT_EQ(back, cloud);
  const PointCloud from_memory = parse_kitti_bin(cloud.data(), 48, "upload");
  EXPECT_EQ(from_memory, cloud);
  EXPECT_EQ(read_point_cloud(dir.file("a.bin")), cloud);
}

TEST(PointCloud, EmptyBinIsAnEmptyCloud) {
  EXPECT_EQ(parse_kitti_bin(nullptr, 0, "upload").rows(), 0);
}

TEST(PointCloud, SizeNotMultipleOf16IsAnError) {
  testing::TempDir dir;
  testing::write_text(dir.file("bad.bin"), std::string(20, '\0'));
  EXPECT_VOXELD_ERROR(read_kitti_bin(dir.file("bad.bin")), "bad.bin", "size 20 bytes is not a multiple of 16");
  const char bytes[17] = {};
  EXPECT_VOXELD_ERROR(parse_kitti_bin(bytes, 17, "upload"), "upload", "not a multiple of 16");
}

TEST(PointCloud, NaNAndInfAreErrorsNamingPointAndField) {
  PointCloud cloud = sample_cloud();
  cloud(1, 2) = std::numeric_limits<float>::quiet_NaN();
  EXPECT_VOXELD_ERROR(parse_kitti_bin(cloud.data(), 48, "upload"), "upload", "field z", "NaN at point 1",
                      "byte offset 16");
  cloud = sample_cloud();
  cloud(2, 3) = std::numeric_limits<float>::infinity();
  testing::TempDir dir;
  write_kitti_bin(dir.file("inf.bin"), cloud);
  EXPECT_VOXELD_ERROR(read_kitti_bin(dir.file("inf.bin")), "inf.bin", "field reflectance", "Inf at point 2");
}

TEST(PointCloud, MissingFileIsNotFound) {
  try {
    read_kitti_bin("/nonexistent/000000.bin");
    FAIL();
  } catch (const Error& e) {
    EXPECT_EQ(e.kind(), Error::Kind::NotFound);
    EXPECT_NE(std::string(e.what()).find("/nonexistent/000000.bin"), std::string::npos);
  }
}

TEST(PointCloud, PcdWithAndWithoutIntensity) {
  testing::TempDir dir;
  testing::write_text(dir.file("xyzi.pcd"),
                      "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
                      "WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3 0.5\n-1 -2 -3 0.25\n");
  const PointCloud a = read_pcd(dir.file("xyzi.pcd"));
  ASSERT_EQ(a.rows(), 2);
  EXPECT_FLOAT_EQ(a(1, 0), -1.0f);
  EXPECT_FLOAT_EQ(a(1, 3), 0.25f);
  testing::write_text(dir.file("xyz.pcd"),
                      "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                      "WIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA ascii\n4 5 6\n");
  const PointCloud b = read_point_cloud(dir.file("xyz.pcd"));
  ASSERT_EQ(b.rows(), 1);
  EXPECT_FLOAT_EQ(b(0, 2), 6.0f);
  EXPECT_FLOAT_EQ(b(0, 3), 0.0f);
}

TEST(PointCloud, PlyWithIntensity) {
  testing::TempDir dir;
  testing::write_text(dir.file("a.ply"),
                      "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
                      "property float intensity\nend_header\n1 2 3 0.5\n7 8 9 0.125\n");
  const PointCloud a = read_ply(dir.file("a.ply"));
  ASSERT_EQ(a.rows(), 2);
  EXPECT_FLOAT_EQ(a(1, 1), 8.0f);
  EXPECT_FLOAT_EQ(a(1, 3), 0.125f);
}

TEST(PointCloud, BrokenPcdAndUnknownExtensionAreErrors) {
  testing::TempDir dir;
  testing::write_text(dir.file("broken.pcd"), "this is not a pcd file\n");
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("broken.pcd")), "broken.pcd:1", "not a PCD header keyword");
  testing::write_text(dir.file("short.pcd"),
                      "VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n");
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("short.pcd")), "short.pcd", "field SIZE", "2 entries for 3 fields");
  testing::write_text(dir.file("nodata.pcd"), "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\n");
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("nodata.pcd")), "nodata.pcd", "field POINTS", "missing from the PCD header");
  testing::write_text(dir.file("broken.ply"), "this is not a ply file\n");
  EXPECT_VOXELD_ERROR(read_ply(dir.file("broken.ply")), "broken.ply", "not a readable PLY file");
  testing::write_text(dir.file("noxyz.pcd"),
                      "VERSION 0.7\nFIELDS a b\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\n"
                      "WIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA ascii\n4 5\n");
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("noxyz.pcd")), "noxyz.pcd", "field x");
  EXPECT_VOXELD_ERROR(read_point_cloud(dir.file("cloud.xyz")), "unknown point cloud format '.xyz'");
  EXPECT_VOXELD_ERROR(read_ply(dir.file("missing.ply")), "missing.ply", "no such file");
}

TEST(PointCloud, UploadsInEveryFormatParseFromMemory) {
  const std::string pcd =
      "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
      "WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3 0.5\n-1 -2 -3 0.25\n";
  const PointCloud a = parse_point_cloud(pcd.data(), pcd.size(), "pcd", "upload 'a.pcd'");
  ASSERT_EQ(a.rows(), 2);
  EXPECT_FLOAT_EQ(a(1, 2), -3.0f);
  const std::string ply =
      "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
      "property float intensity\nend_header\n7 8 9 0.125\n";
  const PointCloud b = parse_point_cloud(ply.data(), ply.size(), "ply", "upload");
  ASSERT_EQ(b.rows(), 1);
  EXPECT_FLOAT_EQ(b(0, 3), 0.125f);
  const PointCloud c = parse_point_cloud(a.data(), static_cast<size_t>(a.size()) * sizeof(float), "bin", "upload");
  EXPECT_TRUE(c.isApprox(a));
  // Errors name the upload, never the temporary file it went through.
  const std::string broken = "this is not a pcd file\n";
  try {
    parse_point_cloud(broken.data(), broken.size(), "pcd", "upload 'b.pcd'");
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("upload 'b.pcd'"), std::string::npos) << e.what();
    EXPECT_EQ(std::string(e.what()).find("voxeld-cloud-"), std::string::npos) << e.what();
  }
  EXPECT_VOXELD_ERROR(parse_point_cloud(broken.data(), broken.size(), "las", "upload"), "upload",
                      "unknown point cloud format 'las'");
  EXPECT_EQ(cloud_format_of("dir.v2/000008.BIN"), "bin");
  EXPECT_EQ(cloud_format_of("dir.v2/scan"), "");
}

// Sizes a header claims are checked against the bytes the file holds before anything is allocated (a 100-byte PLY
// claiming 10^11 vertices once cost 65 s and 14.7 GB), and every reader honours a point limit.
TEST(PointCloud, ClaimedSizesAreCheckedBeforeAnythingIsRead) {
  testing::TempDir dir;
  testing::write_text(dir.file("huge.ply"),
                      "ply\nformat binary_little_endian 1.0\nelement vertex 100000000000\nproperty float x\n"
                      "property float y\nproperty float z\nend_header\n" +
                          std::string(12, '\0'));
  EXPECT_VOXELD_ERROR(read_ply(dir.file("huge.ply")), "huge.ply", "claims 100000000000 points", "holds 12");
  testing::write_text(dir.file("huge_ascii.ply"),
                      "ply\nformat ascii 1.0\nelement vertex 1000\nproperty float x\nproperty float y\n"
                      "property float z\nend_header\n1 2 3\n");
  EXPECT_VOXELD_ERROR(read_point_cloud(dir.file("huge_ascii.ply")), "claims 1000 points");
  testing::write_text(dir.file("huge.pcd"),
                      "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 100000000000\n"
                      "HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 100000000000\nDATA binary\n" +
                          std::string(24, '\0'));
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("huge.pcd")), "huge.pcd", "field POINTS", "claims 100000000000 points");
  testing::write_text(dir.file("mismatch.pcd"),
                      "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\nHEIGHT 1\nPOINTS 2\n"
                      "DATA ascii\n1 2 3\n4 5 6\n");
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("mismatch.pcd")), "mismatch.pcd:7", "not WIDTH x HEIGHT");
  // Found by tests/fuzz/pcd_fuzz.cpp and ply_fuzz.cpp (the inputs are in tests/fuzz/regressions): PCL's reader
  // reads on past DATA and took a "COLUMNS" line in binary data for the header (freed memory read); a header
  // keyword twice, a non-scalar coordinate, a DATA line running to the end, and no points at all.
  const std::string header =
      "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\n"
      "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA binary\n";
  std::string columns = header + "COLUMNS x y z\n";
  columns.append(36 - 14, '\0');
  testing::write_text(dir.file("columns.pcd"), columns);
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("columns.pcd")), "columns.pcd", "field COLUMNS", "PCL would read it");
  std::string twice = header;
  twice.replace(twice.find("WIDTH 3"), 7, "WIDTH 0\nWIDTH 3");
  twice.append(36, '\0');
  testing::write_text(dir.file("twice.pcd"), twice);
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("twice.pcd")), "twice.pcd:7", "field WIDTH", "listed twice");
  std::string vector_z = header;
  vector_z.replace(vector_z.find("COUNT 1 1 1"), 11, "COUNT 1 1 3");
  vector_z.append(3 * 20, '\0');
  testing::write_text(dir.file("vector_z.pcd"), vector_z);
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("vector_z.pcd")), "vector_z.pcd", "field z", "single float32");
  testing::write_text(dir.file("blank.pcd"), "\t\n" + header + std::string(36, '\0'));
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("blank.pcd")), "blank.pcd:1", "starts with a keyword");
  std::string indented = header;
  indented.replace(indented.find("DATA binary"), 11, "DATA ascii");
  testing::write_text(dir.file("indented.pcd"), indented + "1 2 3\n FIELDS.3\n4 5 6\n");
  EXPECT_VOXELD_ERROR(read_pcd(dir.file("indented.pcd")), "indented.pcd", "field FIELDS", "PCL would read it");
  std::string to_end = header;
  to_end.back() = '\t';
  to_end.append(36, '\1');
  testing::write_text(dir.file("to_end.pcd"), to_end);
  EXPECT_THROW(read_pcd(dir.file("to_end.pcd")), Error);
  testing::write_text(dir.file("empty.ply"),
                      "ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n"
                      "property float y\nproperty float z\nend_header\n");
  EXPECT_EQ(read_ply(dir.file("empty.ply")).rows(), 0);
  testing::write_text(dir.file("hang.ply"),
                      "ply\nformat binary_little_endian 1.0\nelement nothing 388888888888888888\nelement vertex 1\n"
                      "property float x\nproperty float y\nproperty float z\nend_header\n" +
                          std::string(12, '\0'));
  EXPECT_VOXELD_ERROR(read_ply(dir.file("hang.ply")), "hang.ply:3", "'nothing' has entries but no properties");
  // A binary PCD that holds what it claims still reads.
  std::string ok =
      "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\n"
      "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA binary\n";
  const float xyz[6] = {1, 2, 3, 4, 5, 6};
  ok.append(reinterpret_cast<const char*>(xyz), sizeof(xyz));
  testing::write_text(dir.file("ok.pcd"), ok);
  ASSERT_EQ(read_pcd(dir.file("ok.pcd")).rows(), 2);
  // The limit: an Error of kind TooLarge, before the points are read.
  for (const std::string name : {"ok.pcd", "a.bin"}) {
    if (name == "a.bin") write_kitti_bin(dir.file(name), PointCloud::Zero(2, 4));
    try {
      read_point_cloud(dir.file(name), 1);
      FAIL() << name;
    } catch (const Error& e) {
      EXPECT_EQ(e.kind(), Error::Kind::TooLarge) << e.what();
      EXPECT_NE(std::string(e.what()).find("2 points, over the limit of 1"), std::string::npos) << e.what();
    }
    EXPECT_EQ(read_point_cloud(dir.file(name), 2).rows(), 2);
  }
}

}  // namespace
}  // namespace voxeld
