// Point clouds as KITTI stores them: (N, 4) float32 [x, y, z, reflectance] in the LiDAR frame, row-major so the
// memory layout is exactly a .bin file's and a read is one copy.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <string>

namespace voxeld {

using PointCloud = Eigen::Matrix<float, Eigen::Dynamic, 4, Eigen::RowMajor>;  // (N, 4) [x, y, z, r]

// Every reader takes `max_points` (0: no limit): a file that holds or claims more points is an Error of kind
// TooLarge before anything is allocated for them. Sizes a PCD or PLY header claims are checked against the bytes the
// file holds first, so a 100-byte file cannot ask for 10^11 points.

// KITTI .bin: float32 x, y, z, reflectance, 16 bytes a point. Throws naming the file when the size is not a
// multiple of 16 or a value is NaN/Inf (with the point index and field).
PointCloud read_kitti_bin(const std::string& path, long max_points = 0);

// The same from memory (an HTTP upload); `name` appears in error messages in place of a path.
PointCloud parse_kitti_bin(const void* data, size_t size_bytes, const std::string& name, long max_points = 0);

void write_kitti_bin(const std::string& path, const PointCloud& cloud);

// PCD and PLY through PCL: x, y, z and intensity where the file has it (0 otherwise).
PointCloud read_pcd(const std::string& path, long max_points = 0);
PointCloud read_ply(const std::string& path, long max_points = 0);

// Dispatches on the extension: .bin, .pcd, .ply.
PointCloud read_point_cloud(const std::string& path, long max_points = 0);

// The extension of a file name, lower-case and without the dot ("bin" for "000008.BIN"); empty when it has none.
std::string cloud_format_of(const std::string& file_name);

// A cloud from memory (an upload) in `format` (bin, pcd or ply); `name` appears in error messages in place of a
// path. PCL reads only files, so PCD and PLY go through a private temporary file that is removed again.
PointCloud parse_point_cloud(const void* data, size_t size_bytes, const std::string& format, const std::string& name,
                             long max_points = 0);

// Throws TooLarge naming `name` when 0 < max_points < points.
void check_point_limit(long points, long max_points, const std::string& name);

// Throws naming `name`, the point and the field when any value is NaN or Inf.
void check_finite(const PointCloud& cloud, const std::string& name);

}  // namespace voxeld
