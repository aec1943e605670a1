#include "http/requests.h"

#include <strings.h>

#include <algorithm>
#include <sstream>
#include <stdexcept>

#include "common/error.h"
#include "common/text.h"
#include "io/image_header.h"

namespace voxeld::http {

using json = nlohmann::json;

namespace {

// A number in [lo, hi] from the JSON body or the query; none when neither has it.
std::optional<double> optional_number(const httplib::Request& req, const json* body, const char* key, double lo,
                                      double hi) {
  double v = 0;
  if (body != nullptr && body->contains(key)) {
    if (!(*body)[key].is_number()) throw ApiError(ErrorType::InvalidRequest, std::string(key) + " must be a number");
    v = (*body)[key].get<double>();
  } else if (req.has_param(key)) {
    try {
      size_t used = 0;
      const std::string text = req.get_param_value(key);
      v = std::stod(text, &used);
      if (used != text.size()) throw std::invalid_argument(key);
    } catch (const std::exception&) {
      throw ApiError(ErrorType::InvalidRequest, std::string(key) + " must be a number");
    }
  } else {
    return std::nullopt;
  }
  if (!(v >= lo && v <= hi)) {
    throw ApiError(ErrorType::Unprocessable, std::string(key) + " = " + std::to_string(v) + " is outside [" +
                                                 std::to_string(lo) + ", " + std::to_string(hi) + "]");
  }
  return v;
}

// The same, -1 where neither has it (the detection options, whose -1 means "the model's own").
double number_param(const httplib::Request& req, const json* body, const char* key, double lo, double hi) {
  return optional_number(req, body, key, lo, hi).value_or(-1);
}

}  // namespace

std::string string_field(const json& body, const char* key, bool required) {
  if (!body.contains(key)) {
    if (required) throw ApiError(ErrorType::InvalidRequest, std::string("missing field '") + key + "'");
    return "";
  }
  if (!body[key].is_string())
    throw ApiError(ErrorType::InvalidRequest, std::string("field '") + key + "' must be a string");
  return body[key].get<std::string>();
}

json parse_json_body(const httplib::Request& req) {
  const std::string type = req.get_header_value("Content-Type");
  if (!req.body.empty() && type.rfind("application/json", 0) != 0) {
    throw ApiError(ErrorType::UnsupportedMediaType, "Content-Type '" + type + "': send application/json");
  }
  // nlohmann's parser is iterative; the callback sees each value's depth as it is read.
  const auto depth_limit = [](int depth, json::parse_event_t, json&) {
    if (depth > kMaxJsonDepth)
      throw ApiError(ErrorType::InvalidRequest,
                     "body nests JSON deeper than " + std::to_string(kMaxJsonDepth) + " levels");
    return true;
  };
  try {
    return json::parse(req.body, depth_limit);
  } catch (const json::exception& e) {
    throw ApiError(ErrorType::InvalidRequest, std::string("body is not valid JSON: ") + e.what());
  }
}

namespace {

// PARAM=VALUE or PARAM="VALUE" of a header value's ';'-separated parameters; "" when absent.
std::string header_parameter(const std::string& value, const std::string& name) {
  size_t p = value.find(';');
  while (p != std::string::npos) {
    const size_t next = value.find(';', p + 1);
    const std::string item(text::trim(
        std::string_view(value).substr(p + 1, next == std::string::npos ? std::string::npos : next - p - 1)));
    const size_t eq = item.find('=');
    if (eq != std::string::npos &&
        strcasecmp(std::string(text::trim(std::string_view(item).substr(0, eq))).c_str(), name.c_str()) == 0) {
      std::string v(text::trim(std::string_view(item).substr(eq + 1)));
      if (v.size() >= 2 && v.front() == '"' && v.back() == '"') v = v.substr(1, v.size() - 2);
      return v;
    }
    p = next;
  }
  return "";
}

[[noreturn]] void bad_multipart(const std::string& what) {
  throw ApiError(ErrorType::InvalidRequest, "multipart body: " + what);
}

}  // namespace

httplib::MultipartFormDataMap parse_multipart(const std::string& body, const std::string& boundary) {
  if (boundary.empty() || boundary.size() > 70) bad_multipart("Content-Type needs a boundary of 1 to 70 characters");
  const std::string dash = "--" + boundary;
  size_t p = body.rfind(dash, 0) == 0 ? 0 : body.find("\r\n" + dash);
  if (p == std::string::npos) bad_multipart("no boundary '" + boundary + "' in it");
  p += p == 0 ? dash.size() : dash.size() + 2;
  httplib::MultipartFormDataMap parts;
  while (body.compare(p, 2, "--") != 0) {  // "--" after a boundary closes the body
    if (body.compare(p, 2, "\r\n") != 0) bad_multipart("a boundary not followed by a line end");
    const size_t head_end = body.find("\r\n\r\n", p + 2);
    if (head_end == std::string::npos) bad_multipart("a part without the blank line that ends its headers");
    httplib::MultipartFormData part;
    for (size_t line = p + 2; line < head_end;) {
      const size_t end = std::min(body.find("\r\n", line), head_end);
      const std::string header = body.substr(line, end - line);
      const size_t colon = header.find(':');
      const std::string name(text::trim(std::string_view(header).substr(0, colon)));
      const std::string value(colon == std::string::npos ? "" : text::trim(std::string_view(header).substr(colon + 1)));
      if (strcasecmp(name.c_str(), "Content-Disposition") == 0) {
        part.name = header_parameter(value, "name");
        part.filename = header_parameter(value, "filename");
      } else if (strcasecmp(name.c_str(), "Content-Type") == 0) {
        part.content_type = value;
      }
      line = end + 2;
    }
    if (part.name.empty()) bad_multipart("a part without a name (Content-Disposition: form-data; name=...)");
    const size_t content = head_end + 4;
    const size_t next = body.find("\r\n" + dash, content);
    if (next == std::string::npos) bad_multipart("part '" + part.name + "' is not closed by the boundary");
    part.content = body.substr(content, next - content);
    parts.emplace(part.name, std::move(part));
    p = next + 2 + dash.size();
  }
  return parts;
}

void read_body(httplib::Request& req, const httplib::ContentReader& reader, size_t max_bytes,
               const std::function<void(size_t)>& progress, const std::function<std::string()>& why_unread) {
  size_t total = 0;
  bool over = false;
  // Debian's httplib 0.11.4 parses multipart bodies as they stream in, and refuses a valid one whose first piece is
  // shorter than its boundary (17 of 17 such chunkings: found by the chunking property test; a Content-Length
  // upload whose first read ends just past the headers is the same). So every body is read as bytes, and a
  // multipart one split here once it is whole: httplib reads as multipart what its Content-Type says, so the type
  // is set aside while it reads (the request is httplib's own, mutable for the connection; routes see it const).
  const bool multipart = req.is_multipart_form_data();
  const std::string type = req.get_header_value("Content-Type");
  if (multipart) {
    req.headers.erase("Content-Type");
    req.headers.emplace("Content-Type", "application/octet-stream");
  }
  req.body.clear();
  const bool ok = reader([&](const char* data, size_t n) {
    total += n;
    if (total > max_bytes) {
      over = true;
      return false;  // httplib stops reading here
    }
    req.body.append(data, n);
    progress(total);
    return true;
  });
  if (multipart) {
    req.headers.erase("Content-Type");
    req.headers.emplace("Content-Type", type);
  }
  if (over) {
    throw ApiError(ErrorType::PayloadTooLarge,
                   "body over the server's limit of " + std::to_string(max_bytes) + " bytes (--max-body-mb)");
  }
  if (!ok) {
    const std::string why = why_unread ? why_unread() : std::string();
    if (!why.empty()) throw ApiError(ErrorType::InvalidRequest, "the body could not be read: " + why);
    throw ApiError(ErrorType::InvalidRequest,
                   "the body could not be read: a malformed chunk, or the client stopped sending");
  }
  if (multipart) {
    req.files = parse_multipart(req.body, header_parameter(type, "boundary"));
    req.body.clear();  // the parts hold it now
  }
}

CloudRequest parse_cloud_request(const httplib::Request& req, const RequestLimits& limits) {
  if (limits.roots == nullptr) throw std::logic_error("parse_cloud_request: no data roots");
  const DataRoots& roots = *limits.roots;
  CloudRequest c;
  const std::string type = req.get_header_value("Content-Type");
  c.is_json = type.rfind("application/json", 0) == 0;
  if (c.is_json) {
    c.body = parse_json_body(req);
    if (!c.body.is_object()) throw ApiError(ErrorType::InvalidRequest, "body must be a JSON object");
  }
  if (type.rfind("application/octet-stream", 0) == 0) {
    if (req.body.empty()) throw ApiError(ErrorType::InvalidRequest, "empty body: expected a KITTI .bin point cloud");
    // cloud_format: what the body is (bin by default; pcd and ply are read through PCL).
    const std::string format = req.has_param("cloud_format") ? req.get_param_value("cloud_format") : "bin";
    if (format != "bin" && format != "pcd" && format != "ply")
      throw ApiError(ErrorType::InvalidRequest, "cloud_format must be bin, pcd or ply");
    c.points = parse_point_cloud(req.body.data(), req.body.size(), format, "upload", limits.max_points);
    if (req.has_param("calib_path"))
      c.calib = read_calibration(roots.file(req.get_param_value("calib_path"), "calib_path"));
    if (req.has_param("image_path")) c.image_path = roots.file(req.get_param_value("image_path"), "image_path");
  } else if (type.rfind("multipart/form-data", 0) == 0) {
    if (!req.has_file("cloud"))
      throw ApiError(ErrorType::InvalidRequest, "multipart upload needs a 'cloud' part (.bin, .pcd or .ply)");
    const auto cloud = req.get_file_value("cloud");
    if (cloud.content.empty()) throw ApiError(ErrorType::InvalidRequest, "the 'cloud' part is empty");
    // The part's file name says its format; a name without .pcd or .ply is a KITTI .bin.
    std::string format = cloud_format_of(cloud.filename);
    if (format != "pcd" && format != "ply") format = "bin";
    c.points = parse_point_cloud(cloud.content.data(), cloud.content.size(), format, "upload '" + cloud.filename + "'",
                                 limits.max_points);
    if (req.has_file("calib")) c.calib = parse_calibration(req.get_file_value("calib").content, "upload 'calib'");
    if (req.has_file("image")) c.image_bytes = req.get_file_value("image").content;
  } else if (c.is_json) {
    c.points = read_point_cloud(roots.file(string_field(c.body, "path", true), "path"), limits.max_points);
    const std::string calib = string_field(c.body, "calib_path", false);
    if (!calib.empty()) c.calib = read_calibration(roots.file(calib, "calib_path"));
    const std::string image = string_field(c.body, "image_path", false);
    if (!image.empty()) c.image_path = roots.file(image, "image_path");
  } else {
    throw ApiError(
        ErrorType::UnsupportedMediaType,
        "Content-Type '" + type + "': send application/octet-stream, multipart/form-data or application/json");
  }
  // One rule for every source: an empty upload, an empty part and a 0-byte file by path alike.
  if (c.points.rows() == 0) throw ApiError(ErrorType::InvalidRequest, "the point cloud holds no points");
  return c;  // every reader above enforced --max-points (TooLarge, 413) before it allocated the points
}

DetectRequest parse_detect_request(const httplib::Request& req, const RequestLimits& limits) {
  DetectRequest r;
  r.cloud = parse_cloud_request(req, limits);
  const bool is_json = r.cloud.is_json;
  const json& body = r.cloud.body;
  r.score_threshold = number_param(req, is_json ? &body : nullptr, "score_threshold", 0, 1);
  r.nms_iou = number_param(req, is_json ? &body : nullptr, "nms_iou", 0, 1);
  // Boolean options: true/false in JSON, or true/false/1/0 in a query.
  const auto flag = [&](const char* name, bool& out) {
    if (is_json && body.contains(name)) {
      if (!body[name].is_boolean())
        throw ApiError(ErrorType::InvalidRequest, std::string(name) + " must be true or false");
      out = body[name].get<bool>();
    } else if (req.has_param(name)) {
      const std::string v = req.get_param_value(name);
      if (v != "true" && v != "false" && v != "1" && v != "0")
        throw ApiError(ErrorType::InvalidRequest, std::string(name) + " must be true or false, got '" + v + "'");
      out = v == "true" || v == "1";
    }
  };
  flag("first_stage_only", r.first_stage_only);  // a two-stage model answers with its dense head's own boxes
  flag("test_time_flip", r.test_time_flip);      // the cloud and its mirror image, boxes fused
  // fov: front (the model's own range ahead, or the camera's view with a calibration) or full (all around).
  const std::string fov =
      is_json && body.contains("fov") ? string_field(body, "fov", false) : req.get_param_value("fov");
  if (!fov.empty()) r.fov = parse_field_of_view(fov);  // InvalidInput naming the value: a 400
  if (is_json && body.contains("classes")) {
    if (!body["classes"].is_array()) throw ApiError(ErrorType::InvalidRequest, "classes must be a list of names");
    for (const json& c : body["classes"]) {
      if (!c.is_string()) throw ApiError(ErrorType::InvalidRequest, "classes must be a list of names");
      r.classes.push_back(c.get<std::string>());
    }
  } else if (req.has_param("classes")) {
    std::stringstream list(req.get_param_value("classes"));
    for (std::string c; std::getline(list, c, ',');) r.classes.push_back(c);
  }
  r.model = is_json && body.contains("model") ? string_field(body, "model", false) : req.get_param_value("model");
  if (req.has_param("model") && r.model.empty()) throw ApiError(ErrorType::InvalidRequest, "model= names no model");
  r.format = is_json && body.contains("format") ? string_field(body, "format", false) : req.get_param_value("format");
  if (r.format.empty()) r.format = "json";
  r.view = is_json && body.contains("view") ? string_field(body, "view", false) : req.get_param_value("view");
  if (r.view.empty()) r.view = "bev";
  if (r.format != "json" && r.format != "kitti" && r.format != "png")
    throw ApiError(ErrorType::InvalidRequest, "format must be json, kitti or png");
  if (r.view != "bev" && r.view != "camera") throw ApiError(ErrorType::InvalidRequest, "view must be bev or camera");
  if (r.format == "kitti" && !r.cloud.calib)
    throw ApiError(ErrorType::InvalidRequest, "format=kitti needs a calibration (calib_path or a 'calib' part)");
  if (r.format == "png" && r.view == "camera" &&
      (!r.cloud.calib || (r.cloud.image_path.empty() && !r.cloud.image_bytes)))
    throw ApiError(ErrorType::InvalidRequest, "view=camera needs a calibration and the camera image");
  if (r.format == "png" && r.view == "camera") {
    // Its size from the header, before anything decodes it (413 past kMaxImageSide).
    if (r.cloud.image_bytes)
      check_image_header(*r.cloud.image_bytes, "upload 'image'");
    else
      check_image_header(text::read_file_head(r.cloud.image_path, 1 << 16), "image_path");
  }
  return r;
}

namespace {

// 12 (a 3 x 4 [R | t], KITTI's poses.txt) or 16 (4 x 4) numbers, row-major, from a JSON list or "a,b,c,..." in the
// query; R must be a rotation.
std::optional<Eigen::Isometry3d> parse_pose(const httplib::Request& req, const json* body) {
  std::vector<double> v;
  if (body != nullptr && body->contains("pose")) {
    const json& p = (*body)["pose"];
    if (!p.is_array()) throw ApiError(ErrorType::InvalidRequest, "pose must be a list of 12 or 16 numbers");
    for (const json& x : p.flatten()) {
      if (!x.is_number()) throw ApiError(ErrorType::InvalidRequest, "pose must be a list of 12 or 16 numbers");
      v.push_back(x.get<double>());
    }
  } else if (req.has_param("pose")) {
    std::stringstream list(req.get_param_value("pose"));
    for (std::string item; std::getline(list, item, ',');) {
      try {
        size_t used = 0;
        v.push_back(std::stod(item, &used));
        if (used != item.size()) throw std::invalid_argument(item);
      } catch (const std::exception&) {
        throw ApiError(ErrorType::InvalidRequest, "pose must be 12 or 16 comma-separated numbers");
      }
    }
  } else {
    return std::nullopt;
  }
  if (v.size() != 12 && v.size() != 16)
    throw ApiError(ErrorType::InvalidRequest,
                   "pose has " + std::to_string(v.size()) + " numbers: give 12 (3 x 4) or 16 (4 x 4), row-major");
  for (double x : v)
    if (!std::isfinite(x)) throw ApiError(ErrorType::InvalidRequest, "pose holds a number that is not finite");
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  for (size_t i = 0; i < v.size(); ++i) m(static_cast<int>(i / 4), static_cast<int>(i % 4)) = v[i];
  const Eigen::Matrix3d r = m.topLeftCorner<3, 3>();
  if ((r.transpose() * r - Eigen::Matrix3d::Identity()).norm() > 1e-3 || r.determinant() < 0)
    throw ApiError(ErrorType::Unprocessable, "pose: its 3 x 3 part is not a rotation");
  if (v.size() == 16 && (m.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).norm() > 1e-9)
    throw ApiError(ErrorType::Unprocessable, "pose: a 4 x 4 pose's last row must be 0 0 0 1");
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  pose.linear() = r;
  pose.translation() = m.topRightCorner<3, 1>();
  return pose;
}

}  // namespace

StreamFrameRequest parse_stream_frame(const httplib::Request& req, const CloudRequest& cloud) {
  const json* body = cloud.is_json ? &cloud.body : nullptr;
  StreamFrameRequest f;
  f.timestamp = optional_number(req, body, "timestamp", -1e12, 1e12);
  f.pose = parse_pose(req, body);
  TrackerOptions& t = f.options.tracker;
  const auto text = [&](const char* key) {
    return body != nullptr && body->contains(key) ? string_field(*body, key, false) : req.get_param_value(key);
  };
  if (const std::string a = text("association"); !a.empty()) t.association = a;
  if (const std::string e = text("ego_motion"); !e.empty()) f.options.ego_motion = e;
  if (f.options.ego_motion != "none" && f.options.ego_motion != "icp")
    throw ApiError(ErrorType::InvalidRequest, "ego_motion must be none or icp");
  if (f.options.ego_motion == "icp" && f.pose)
    throw ApiError(ErrorType::InvalidRequest, "give a pose or ego_motion=icp, not both");
  if (const auto v = optional_number(req, body, "max_misses", 0, 100)) t.max_misses = static_cast<int>(*v);
  if (const auto v = optional_number(req, body, "min_hits", 1, 100)) t.min_hits = static_cast<int>(*v);
  if (const auto v = optional_number(req, body, "birth_score", 0, 1)) t.birth_score = *v;
  if (const auto v = optional_number(req, body, "min_score", 0, 1)) t.min_score = *v;
  if (const auto v = optional_number(req, body, "max_tracks", 1, kMaxStreamTracks))
    t.max_tracks = static_cast<size_t>(*v);
  else
    t.max_tracks = kDefaultStreamTracks;
  try {
    t.validate();
  } catch (const Error& e) {
    throw ApiError(ErrorType::InvalidRequest, e.what());
  }
  return f;
}

}  // namespace voxeld::http
