// The directories a client may name files in ({"path": ...}, dataset roots of jobs). A name must resolve, symlinks
// included, to somewhere under one of them; anything else is refused with 403.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

namespace voxeld::http {

// A file name a client gives (an ImageSets split or set): 1 to 64 of [A-Za-z0-9_.-], not starting with '-' or '.',
// so it can be neither an option to a job step (--help) nor a path; throws ApiError 400 naming `field`.
void check_file_name(const std::string& name, const std::string& field);

// A checkpoint in the model directory (--model-dir) by its file name, absolute (job steps run elsewhere); throws
// ApiError 404 naming it for a name that is empty, holds '/' or a NUL, or is no file there.
std::string model_dir_file(const std::string& model_dir, const std::string& name);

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
