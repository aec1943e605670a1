// The directories a client may name files in ({"path": ...}, dataset roots of jobs). A name must resolve, symlinks
// included, to somewhere under one of them; anything else is refused with 403.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

namespace voxeld::http {

class DataRoots {
 public:
  explicit DataRoots(const std::vector<std::string>& roots);  // throws voxeld::Error for a missing root
  // The canonical path of an existing regular file (or directory) under a root; throws ApiError 400/403/404.
  std::string file(const std::string& path, const std::string& field) const;
  std::string directory(const std::string& path, const std::string& field) const;
  bool empty() const { return roots_.empty(); }

 private:
  std::filesystem::path inside(const std::string& path, const std::string& field) const;
  std::vector<std::filesystem::path> roots_;
};

}  // namespace voxeld::http
