#include "http/data_roots.h"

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

fs::path DataRoots::inside(const std::string& path, const std::string& field) const {
  if (path.empty()) throw ApiError(ErrorType::InvalidRequest, "field '" + field + "' is empty");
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
