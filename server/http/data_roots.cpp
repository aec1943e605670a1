#include "http/data_roots.h"

#include <algorithm>

#include "common/error.h"
#include "http/api_error.h"

namespace fs = std::filesystem;

namespace voxeld::http {

DataRoots::DataRoots(const std::vector<std::string>& roots) {
  for (const std::string& r : roots) {
    std::error_code ec;
    const fs::path canonical = fs::canonical(r, ec);
    if (ec || !fs::is_directory(canonical)) throw not_found("--data-root " + r + ": no such directory");
    roots_.push_back(canonical);
  }
}

void check_file_name(const std::string& name, const std::string& field) {
  const auto allowed = [](char c) {
    return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_' || c == '.' ||
           c == '-';
  };
  if (name.empty() || name.size() > 64 || name[0] == '-' || name[0] == '.' ||
      !std::all_of(name.begin(), name.end(), allowed)) {
    throw ApiError(ErrorType::InvalidRequest,
                   field +
                       " must be a name of 1 to 64 letters, digits, '_', '.' or '-' that starts with a letter, "
                       "digit or '_' (such as train or val)");
  }
}

std::string model_dir_file(const std::string& model_dir, const std::string& name) {
  std::error_code ec;
  if (model_dir.empty() || name.empty() || name.find('/') != std::string::npos ||
      name.find('\0') != std::string::npos || !fs::is_regular_file(fs::path(model_dir) / name, ec)) {
    throw ApiError(ErrorType::NotFound, "model '" + name + "' is not in the model directory");
  }
  return fs::absolute(fs::path(model_dir) / name).lexically_normal().string();
}

fs::path DataRoots::inside(const std::string& path, const std::string& field) const {
  if (path.empty()) throw ApiError(ErrorType::InvalidRequest, "field '" + field + "' is empty");
  // The file system would see the path cut at the NUL: a different file than the one named.
  if (path.find('\0') != std::string::npos)
    throw ApiError(ErrorType::InvalidRequest, "field '" + field + "' holds a NUL byte");
  std::error_code ec;
  const fs::path canonical = fs::weakly_canonical(fs::path(path), ec);
  bool ok = false;
  for (const fs::path& root : roots_) {
    const auto rel = canonical.lexically_relative(root);
    if (!rel.empty() && *rel.begin() != "..") ok = true;
  }
  if (ec || !ok) {
    throw ApiError(ErrorType::Forbidden, field + " '" + path + "' is outside the server's data roots" +
                                             (roots_.empty() ? " (the server was started without --data-root)" : ""));
  }
  return canonical;
}

std::string DataRoots::file(const std::string& path, const std::string& field) const {
  const fs::path p = inside(path, field);
  std::error_code ec;
  if (!fs::is_regular_file(p, ec)) throw ApiError(ErrorType::NotFound, field + " '" + path + "': no such file");
  return p.string();
}

std::string DataRoots::directory(const std::string& path, const std::string& field) const {
  const fs::path p = inside(path, field);
  std::error_code ec;
  if (!fs::is_directory(p, ec)) throw ApiError(ErrorType::NotFound, field + " '" + path + "': no such directory");
  return p.string();
}

}  // namespace voxeld::http
