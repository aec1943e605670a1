// ImageSets files (kitti/dataset.h): apart from the dataset's frame loading so that scoring links without the
// point cloud and image libraries (the `voxeld` front, server/front.cpp).
#include <algorithm>
#include <cctype>

#include "common/error.h"
#include "common/text.h"
#include "kitti/dataset.h"

namespace voxeld {

std::vector<std::string> read_image_set(const std::string& path) {
  const std::string content = text::read_file(path);
  std::vector<std::string> ids;
  const auto lines = text::split_lines(content);
  for (size_t i = 0; i < lines.size(); ++i) {
    const auto tokens = text::split_whitespace(lines[i]);
    if (tokens.empty()) continue;
    const int line_no = static_cast<int>(i) + 1;
    if (tokens.size() != 1) throw parse_error(path, line_no, "id", "expected one frame id a line");
    const std::string id(tokens[0]);
    if (!std::all_of(id.begin(), id.end(), [](unsigned char c) { return std::isdigit(c); })) {
      throw parse_error(path, line_no, "id", "'" + id + "' is not a frame id (digits only)");
    }
    ids.push_back(id);
  }
  return ids;
}

}  // namespace voxeld
