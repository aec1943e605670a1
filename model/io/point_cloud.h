// Point clouds as KITTI stores them: (N, 4) float32 [x, y, z, reflectance] in the LiDAR frame, row-major so the
// memory layout is exactly a .bin file's and a read is one copy.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <string>

namespace voxeld {

using PointCloud = Eigen::Matrix<float, Eigen::Dynamic, 4, Eigen::RowMajor>;  // (N, 4) [x, y, z, r]

// KITTI .bin: float32 x, y, z, reflectance, 16 bytes a point. Throws naming the file when the size is not a
// multiple of 16 or a value is NaN/Inf (with the point index and field).
PointCloud read_kitti_bin(const std::string& path);

// The same from memory (an HTTP upload); `name` appears in error messages in place of a path.
PointCloud parse_kitti_bin(const void* data, size_t size_bytes, const std::string& name);

void write_kitti_bin(const std::string& path, const PointCloud& cloud);

// PCD and PLY through PCL: x, y, z and intensity where the file has it (0 otherwise).
PointCloud read_pcd(const std::string& path);
PointCloud read_ply(const std::string& path);

// Dispatches on the extension: .bin, .pcd, .ply.
PointCloud read_point_cloud(const std::string& path);

// The extension of a file name, lower-case and without the dot ("bin" for "000008.BIN"); empty when it has none.
std::string cloud_format_of(const std::string& file_name);

// A cloud from memory (an upload) in `format` (bin, pcd or ply); `name` appears in error messages in place of a
// path. PCL reads only files, so PCD and PLY go through a private temporary file that is removed again.
PointCloud parse_point_cloud(const void* data, size_t size_bytes, const std::string& format, const std::string& name);

// Throws naming `name`, the point and the field when any value is NaN or Inf.
void check_finite(const PointCloud& cloud, const std::string& name);

}  // namespace voxeld
