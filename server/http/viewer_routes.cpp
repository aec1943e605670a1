// The web viewer and the routes it reads besides detection and the jobs: GET /viewer (one page and its scripts,
// embedded at build time), the frames of a KITTI tree under a data root, one frame's files and ground truth, and a
// cloud's points as the server reads them (so .pcd and .ply uploads show exactly what the detector saw).
#include <algorithm>
#include <cstring>
#include <filesystem>

#include "common/error.h"
#include "eval/kitti_eval.h"
#include "http/server_impl.h"
#include "kitti/camera_geometry.h"
#include "kitti/dataset.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace voxeld::http {

// server/http/viewer/* and three.js, embedded by CMake (viewer_assets.cpp).
struct WebAsset {
  const char* name;
  const char* content_type;
  const char* data;
  size_t size;
};
extern const WebAsset kViewerAssets[];
extern const size_t kViewerAssetCount;

namespace {

// Nothing the page loads or calls may leave the server's origin; pictures come back as blob: URLs.
constexpr const char* kViewerPolicy =
    "default-src 'self'; img-src 'self' blob: data:; connect-src 'self'; script-src 'self'; style-src 'self'; "
    "object-src 'none'; base-uri 'none'; frame-ancestors 'none'";

void send_asset(httplib::Response& res, const std::string& name) {
  for (size_t i = 0; i < kViewerAssetCount; ++i) {
    const WebAsset& a = kViewerAssets[i];
    if (name != a.name) continue;
    res.set_header("Content-Security-Policy", kViewerPolicy);
    res.set_header("X-Content-Type-Options", "nosniff");
    res.set_header("Cache-Control", "no-cache");
    res.set_content(a.data, a.size, std::string(a.content_type) + "; charset=utf-8");
    return;
  }
  throw ApiError(ErrorType::NotFound, "the viewer has no file '" + name + "'");
}

long integer_param(const httplib::Request& req, const char* key, long fallback, long lo, long hi) {
  if (!req.has_param(key)) return fallback;
  const std::string text = req.get_param_value(key);
  size_t used = 0;
  long v = 0;
  try {
    v = std::stol(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used == 0 || used != text.size())
    throw ApiError(ErrorType::InvalidRequest, std::string(key) + " must be an integer");
  if (v < lo || v > hi) {
    throw ApiError(ErrorType::Unprocessable, std::string(key) + " = " + text + " is outside [" + std::to_string(lo) +
                                                 ", " + std::to_string(hi) + "]");
  }
  return v;
}

json optional_path(const std::string& p) {
  return p.empty() ? json(nullptr) : json(p);
}

json frame_json(const KittiFramePaths& p) {
  return {{"id", p.id},
          {"cloud", p.velodyne},
          {"calib", optional_path(p.calib)},
          {"label", optional_path(p.label)},
          {"image", optional_path(p.image)}};
}

// A frame tree is a KITTI root (ROOT/training, ROOT/testing) or, for raw drives and loose scans, a directory of
// .bin / .pcd / .ply files whose names are the frame ids.
struct FrameTree {
  std::optional<KittiIndex> kitti;
  std::vector<fs::path> clouds;  // sorted, when not a KITTI root
  std::string split;
};

FrameTree open_tree(const std::string& dir, const std::string& split) {
  FrameTree t;
  t.split = split;
  std::error_code ec;
  if (fs::is_directory(fs::path(dir) / "training", ec) || fs::is_directory(fs::path(dir) / "testing", ec)) {
    if (split != "training" && split != "testing")
      throw ApiError(ErrorType::InvalidRequest, "split must be training or testing, got '" + split + "'");
    t.kitti = KittiIndex::open(dir);
    return t;
  }
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    const std::string format = cloud_format_of(e.path().filename().string());
    if (e.is_regular_file(ec) && (format == "bin" || format == "pcd" || format == "ply")) t.clouds.push_back(e.path());
  }
  std::sort(t.clouds.begin(), t.clouds.end());
  return t;
}

std::vector<std::string> tree_ids(const FrameTree& t, const std::string& set) {
  if (t.kitti) {
    if (set.empty()) return t.kitti->frame_ids(t.split);
    check_file_name(set, "set");  // a long one made the file system throw, with the server's path in its message
    return t.kitti->image_set(set);
  }
  if (!set.empty()) throw ApiError(ErrorType::InvalidRequest, "set needs a KITTI tree (ROOT/ImageSets)");
  std::vector<std::string> ids;
  for (const fs::path& p : t.clouds) ids.push_back(p.stem().string());
  return ids;
}

KittiFramePaths tree_paths(const FrameTree& t, const std::string& id) {
  if (t.kitti) return t.kitti->paths(id, t.split);
  for (const fs::path& p : t.clouds) {
    if (p.stem().string() == id) return KittiFramePaths{id, p.string(), "", "", ""};
  }
  throw ApiError(ErrorType::NotFound, "no frame '" + id + "'");
}

}  // namespace

void Server::Impl::viewer_routes() {
  http.Get("/", wrap("/", false, Access::Public,
                     [](const httplib::Request&, httplib::Response& res) { res.set_redirect("/viewer"); }));
  // The page and its scripts hold no data, so they are public even with --auth-all: a browser cannot send a
  // Bearer header when it navigates. Every API call the page makes carries the key.
  http.Get("/viewer", wrap("/viewer", false, Access::Public,
                           [](const httplib::Request&, httplib::Response& res) { send_asset(res, "index.html"); }));
  http.Get(R"(/viewer/([A-Za-z0-9_.-]+))",
           wrap("/viewer/{file}", false, Access::Public,
                [](const httplib::Request& req, httplib::Response& res) { send_asset(res, req.matches[1]); }));

  http.Get("/v1/frames",
           wrap("/v1/frames", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
             if (!req.has_param("root")) throw ApiError(ErrorType::InvalidRequest, "missing query parameter 'root'");
             const std::string root = roots.directory(req.get_param_value("root"), "root");
             const std::string split = req.has_param("split") ? req.get_param_value("split") : "training";
             const std::string set = req.has_param("set") ? req.get_param_value("set") : "";
             const long offset = integer_param(req, "offset", 0, 0, 100000000);
             const long limit = integer_param(req, "limit", 200, 1, 1000);
             const FrameTree tree = open_tree(root, split);
             const std::vector<std::string> ids = tree_ids(tree, set);
             json frames = json::array();
             for (long i = offset; i < static_cast<long>(ids.size()) && i < offset + limit; ++i)
               frames.push_back(frame_json(tree_paths(tree, ids[static_cast<size_t>(i)])));
             send_json(res, 200,
                       {{"root", root},
                        {"layout", tree.kitti ? "kitti" : "files"},
                        {"split", tree.kitti ? json(split) : json(nullptr)},
                        {"set", set.empty() ? json(nullptr) : json(set)},
                        {"total", ids.size()},
                        {"offset", offset},
                        {"frames", frames}});
           }));

  // One frame: its files and, with a label and a calibration, its ground truth as LiDAR-frame boxes.
  http.Get(
      R"(/v1/frames/([A-Za-z0-9_.-]+))",
      wrap("/v1/frames/{id}", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
        if (!req.has_param("root")) throw ApiError(ErrorType::InvalidRequest, "missing query parameter 'root'");
        const std::string root = roots.directory(req.get_param_value("root"), "root");
        const std::string split = req.has_param("split") ? req.get_param_value("split") : "training";
        const FrameTree tree = open_tree(root, split);
        const std::string id = req.matches[1];
        const std::vector<std::string> ids = tree_ids(tree, "");
        if (std::find(ids.begin(), ids.end(), id) == ids.end())
          throw ApiError(ErrorType::NotFound, "no frame '" + id + "' in " + root);
        const KittiFramePaths paths = tree_paths(tree, id);
        json out = frame_json(paths);
        json truth = json::array();
        if (!paths.label.empty() && !paths.calib.empty()) {
          const Calibration calib = read_calibration(paths.calib);
          for (const KittiObject& o : read_labels(paths.label)) {
            if (o.is_dontcare()) continue;  // a 2D region only
            const Box3D b = camera_to_lidar_box(o.box, calib);
            const auto difficulty = eval::difficulty_of(o);
            truth.push_back({{"label", o.type},
                             {"box", b.as_array()},
                             {"truncated", o.truncated},
                             {"occluded", o.occluded},
                             {"difficulty", difficulty ? json(eval::difficulty_name(*difficulty)) : json(nullptr)}});
          }
        }
        out["ground_truth"] = truth;
        send_json(res, 200, out);
      }));

  // The points of a cloud as the server reads it: KITTI .bin bytes (float32 x, y, z, reflectance a point).
  post("/v1/points", "/v1/points", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
    const CloudRequest c = parse_cloud_request(req, request_limits());
    res.set_header("X-Voxeld-Points", std::to_string(c.points.rows()));
    res.set_content(reinterpret_cast<const char*>(c.points.data()),
                    static_cast<size_t>(c.points.size()) * sizeof(float), "application/octet-stream");
  });
}

}  // namespace voxeld::http
