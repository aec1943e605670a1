// POST /v1/detect's request as the route parses it (http/requests.h: parse_detect_request), driven directly with
// an httplib::Request built from the input:
//   line 1: the Content-Type; line 2: the query, KEY=VALUE pairs joined by '&' (not decoded); then the body. For
//   multipart/form-data the body is parts separated by "\n--part\n", each "NAME\nFILENAME\nCONTENT".
// JSON bodies name files under a data root holding one small frame (a .bin and, where ../shared has one, a real
// calib). A request is accepted or refused with ApiError or voxeld::Error (a 4xx); anything else is a finding.
#include <filesystem>
#include <fstream>

#include "fuzz_support.h"
#include "http/requests.h"

namespace {

const std::filesystem::path kRoot = std::filesystem::temp_directory_path() / "voxeld-fuzz-detect";

const voxeld::http::DataRoots& roots() {
  static const voxeld::http::DataRoots* r = [] {
    std::filesystem::create_directories(kRoot / "tree");
    const float points[12] = {5, 1, -1, 0.5f, 10, -2, 0, 0.25f, 20, 3, -1.5f, 0.75f};
    std::ofstream(kRoot / "tree/000000.bin", std::ios::binary)
        .write(reinterpret_cast<const char*>(points), sizeof(points));
    std::error_code ec;
    std::filesystem::copy_file(VOXELD_SHARED_DIR "/kitti/training/calib/000000.txt", kRoot / "tree/000000.txt",
                               std::filesystem::copy_options::overwrite_existing, ec);
    return new voxeld::http::DataRoots({kRoot.string()});
  }();
  return *r;
}

std::string_view take_line(std::string_view& rest) {
  const size_t end = rest.find('\n');
  const std::string_view line = rest.substr(0, end);
  rest = end == std::string_view::npos ? std::string_view() : rest.substr(end + 1);
  return line;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  std::string_view rest = voxeld::fuzz::text_of(data, size);
  httplib::Request req;
  req.method = "POST";
  req.path = "/v1/detect";
  const std::string type(take_line(rest));
  req.headers.emplace("Content-Type", type);
  std::string_view query = take_line(rest);
  while (!query.empty()) {
    const size_t amp = query.find('&');
    const std::string_view pair = query.substr(0, amp);
    const size_t eq = pair.find('=');
    req.params.emplace(std::string(pair.substr(0, eq)),
                       eq == std::string_view::npos ? std::string() : std::string(pair.substr(eq + 1)));
    query = amp == std::string_view::npos ? std::string_view() : query.substr(amp + 1);
  }
  if (type.rfind("multipart/form-data", 0) == 0) {
    while (!rest.empty()) {
      const size_t end = rest.find("\n--part\n");
      std::string_view part = rest.substr(0, end);
      rest = end == std::string_view::npos ? std::string_view() : rest.substr(end + 8);
      httplib::MultipartFormData item;
      item.name = std::string(take_line(part));
      item.filename = std::string(take_line(part));
      item.content = std::string(part);
      req.files.emplace(item.name, item);
    }
  } else {
    req.body = std::string(rest);
  }
  const voxeld::http::RequestLimits limits{100000, &roots()};
  try {
    voxeld::http::parse_detect_request(req, limits);
  } catch (const voxeld::http::ApiError&) {
  } catch (const voxeld::Error&) {
  }
  return 0;
}
