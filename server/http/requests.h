// The detection route's request, parsed into typed structs in one place (and the points route's cloud): the
// body (a KITTI .bin, PCD or PLY upload, multipart parts, or JSON naming files under the data roots), the query
// and the JSON options. No model and no LibTorch here: tests/fuzz/detect_request_fuzz.cpp drives it directly.
#pragma once

#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "detector/surround.h"
#include "http/api_error.h"
#include "http/data_roots.h"
#include "io/point_cloud.h"
#include "kitti/calib.h"
#include "service/stream_options.h"

// After Eigen (pulled in above): httplib includes <resolv.h>, whose `_res` macro breaks Eigen's headers.
#include <httplib.h>

namespace voxeld::http {

// Request JSON nests at most this deep: deeper bodies are refused while they parse, before anything walks them
// (a recursive copy of 100,000 nested objects overflowed the stack).
constexpr int kMaxJsonDepth = 32;
nlohmann::json parse_json_body(const httplib::Request& req);  // throws ApiError 400 / 415

// A POST's body read through httplib's ContentReader into req.body (or req.files for multipart), chunked or not,
// refused with ApiError 413 as soon as it passes max_bytes (nothing past it is buffered) and 400 when it cannot be
// read (its message from `why_unread` where that knows, say a malformed chunk); every piece is reported to
// `progress` (the connection's deadline follows what arrives). `req` is the request the reader belongs to.
void read_body(httplib::Request& req, const httplib::ContentReader& reader, size_t max_bytes,
               const std::function<void(size_t bytes_so_far)>& progress,
               const std::function<std::string()>& why_unread = {});
// A whole multipart/form-data body's parts by name (RFC 7578); throws ApiError 400 naming what is malformed.
httplib::MultipartFormDataMap parse_multipart(const std::string& body, const std::string& boundary);
// A string field of a JSON body; "" when absent and not required. Throws ApiError 400.
std::string string_field(const nlohmann::json& body, const char* key, bool required);

struct RequestLimits {
  long max_points = 0;               // --max-points (0: none)
  const DataRoots* roots = nullptr;  // where {"path"}, calib_path and image_path may point
};

// The point cloud of a detection or points request, parsed from its body: an upload (octet-stream, or multipart
// with 'cloud', 'calib' and 'image' parts) or JSON naming files under the data roots.
struct CloudRequest {
  PointCloud points;  // (N, 4), at most max_points rows
  std::optional<Calibration> calib;
  std::string image_path;                  // a frame's camera image under a data root
  std::optional<std::string> image_bytes;  // an uploaded camera image
  bool is_json = false;
  nlohmann::json body;  // the JSON body's other fields (options)
};
// Throws ApiError 400/403/404/413/415 (and voxeld::Error for unreadable files, mapped the same way).
CloudRequest parse_cloud_request(const httplib::Request& req, const RequestLimits& limits);

// POST /v1/detect: the cloud and the options, from the JSON body or the query.
struct DetectRequest {
  CloudRequest cloud;
  std::string model;            // a served model's name; empty: the default (checked against them by the route)
  double score_threshold = -1;  // -1: the model's own
  double nms_iou = -1;
  bool first_stage_only = false;
  FieldOfView fov = FieldOfView::Front;  // full: all around the sensor (net/surround.h)
  bool test_time_flip = false;           // the cloud and its mirror image, boxes fused
  std::vector<std::string> classes;      // empty: every class the model detects (checked against it by the route)
  std::string format = "json";           // json | kitti | png
  std::string view = "bev";              // bev | camera (png)
};
DetectRequest parse_detect_request(const httplib::Request& req, const RequestLimits& limits);

// POST /v1/streams/{name}/frames: what /v1/detect takes (parsed by parse_detect_request) and the frame's time,
// pose and the stream's tracker options, from the JSON body or the query.
constexpr double kMaxStreamTracks = 1024;
constexpr size_t kDefaultStreamTracks = 256;
struct StreamFrameRequest {
  std::optional<double> timestamp;        // seconds, increasing along the stream
  std::optional<Eigen::Isometry3d> pose;  // the scan's LiDAR frame -> a fixed world frame
  service::StreamOptions options;         // a stream's own: its first frame sets them, later ones must agree
};
StreamFrameRequest parse_stream_frame(const httplib::Request& req, const CloudRequest& cloud);

}  // namespace voxeld::http
