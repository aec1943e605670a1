#include "io/point_cloud.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <system_error>

#include "common/error.h"
#include "common/text.h"

namespace voxeld {

namespace {

constexpr size_t kBytesPerPoint = 4 * sizeof(float);

void check_size(size_t size_bytes, const std::string& name) {
  if (size_bytes % kBytesPerPoint != 0) {
    throw parse_error(
        name, 0, "",
        "size " + std::to_string(size_bytes) + " bytes is not a multiple of 16 (float32 x, y, z, reflectance a point)");
  }
}

}  // namespace

void check_finite(const PointCloud& cloud, const std::string& name) {
  // One pass over the raw floats; only on a hit do we work out which point and field it was.
  const float* values = cloud.data();
  const size_t count = static_cast<size_t>(cloud.size());
  // A float is NaN or Inf exactly when its exponent bits are all ones; on the bits this loop vectorises.
  const uint32_t* bits = reinterpret_cast<const uint32_t*>(values);
  uint32_t any_non_finite = 0;
  for (size_t i = 0; i < count; ++i) any_non_finite |= ((bits[i] & 0x7f800000u) == 0x7f800000u);
  if (!any_non_finite) return;
  static const char* kFields[4] = {"x", "y", "z", "reflectance"};
  for (size_t i = 0; i < count; ++i) {
    if (!std::isfinite(values[i])) {
      const size_t point = i / 4;
      throw parse_error(name, 0, kFields[i % 4],
                        std::string(std::isnan(values[i]) ? "NaN" : "Inf") + " at point " + std::to_string(point) +
                            " (byte offset " + std::to_string(point * kBytesPerPoint) + ")");
    }
  }
}

void check_point_limit(long points, long max_points, const std::string& name) {
  if (max_points > 0 && points > max_points) {
    throw Error(Error::Kind::TooLarge, name + ": the cloud has " + std::to_string(points) +
                                           " points, over the limit of " + std::to_string(max_points));
  }
}

PointCloud read_kitti_bin(const std::string& path, long max_points) {
  struct stat info {};
  if (stat(path.c_str(), &info) != 0) {
    if (errno == ENOENT) throw not_found(path + ": no such file");
    throw io_error(path + ": " + std::generic_category().message(errno));
  }
  if (!S_ISREG(info.st_mode)) throw invalid_input(path + ": not a regular file");
  const size_t size_bytes = static_cast<size_t>(info.st_size);
  check_size(size_bytes, path);
  check_point_limit(static_cast<long>(size_bytes / kBytesPerPoint), max_points, path);

  std::unique_ptr<FILE, int (*)(FILE*)> file(std::fopen(path.c_str(), "rb"), &std::fclose);
  if (!file) throw io_error(path + ": cannot open: " + std::generic_category().message(errno));
  PointCloud cloud(static_cast<Eigen::Index>(size_bytes / kBytesPerPoint), 4);
  if (size_bytes > 0 && std::fread(cloud.data(), 1, size_bytes, file.get()) != size_bytes) {
    throw io_error(path + ": short read");
  }
  check_finite(cloud, path);
  return cloud;
}

PointCloud parse_kitti_bin(const void* data, size_t size_bytes, const std::string& name, long max_points) {
  check_size(size_bytes, name);
  check_point_limit(static_cast<long>(size_bytes / kBytesPerPoint), max_points, name);
  PointCloud cloud(static_cast<Eigen::Index>(size_bytes / kBytesPerPoint), 4);
  if (size_bytes > 0) std::memcpy(cloud.data(), data, size_bytes);
  check_finite(cloud, name);
  return cloud;
}

void write_kitti_bin(const std::string& path, const PointCloud& cloud) {
  const char* bytes = reinterpret_cast<const char*>(cloud.data());
  text::write_file_atomic(path, std::string_view(bytes, static_cast<size_t>(cloud.size()) * sizeof(float)));
}

std::string cloud_format_of(const std::string& path) {
  const size_t dot = path.find_last_of('.');
  const size_t slash = path.find_last_of('/');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  std::string ext = path.substr(dot + 1);
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return ext;
}

PointCloud read_point_cloud(const std::string& path, long max_points) {
  const std::string ext = cloud_format_of(path);
  if (ext == "bin") return read_kitti_bin(path, max_points);
  if (ext == "pcd") return read_pcd(path, max_points);
  if (ext == "ply") return read_ply(path, max_points);
  throw invalid_input(path + ": unknown point cloud format '." + ext + "' (expected .bin, .pcd or .ply)");
}

PointCloud parse_point_cloud(const void* data, size_t size_bytes, const std::string& format, const std::string& name,
                             long max_points) {
  if (format == "bin") return parse_kitti_bin(data, size_bytes, name, max_points);
  if (format != "pcd" && format != "ply")
    throw invalid_input(name + ": unknown point cloud format '" + format + "' (expected bin, pcd or ply)");
  const char* dir = std::getenv("TMPDIR");
  std::string file = std::string(dir != nullptr && *dir != '\0' ? dir : "/tmp") + "/voxeld-cloud-XXXXXX." + format;
  const int fd = mkstemps(file.data(), static_cast<int>(format.size() + 1));
  if (fd < 0) throw io_error("cannot create a temporary file for " + name + ": " + std::strerror(errno));
  const char* bytes = static_cast<const char*>(data);
  size_t written = 0;
  while (written < size_bytes) {
    const ssize_t n = ::write(fd, bytes + written, size_bytes - written);
    if (n <= 0) break;
    written += static_cast<size_t>(n);
  }
  ::close(fd);
  try {
    if (written != size_bytes) throw io_error("cannot write the temporary file for " + name);
    PointCloud cloud = format == "pcd" ? read_pcd(file, max_points) : read_ply(file, max_points);
    ::unlink(file.c_str());
    return cloud;
  } catch (const Error& e) {
    ::unlink(file.c_str());
    // The reader names the temporary file; the caller knows the cloud by `name`.
    std::string message = e.what();
    for (size_t at = message.find(file); at != std::string::npos; at = message.find(file, at + name.size()))
      message.replace(at, file.size(), name);
    throw Error(e.kind(), message);
  }
}

}  // namespace voxeld
