#include "http/server.h"

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <thread>

#include "common/error.h"
#include "common/text.h"
#include "detector/results.h"
#include "format/detections_json.h"
#include "http/api_error.h"
#include "io/point_cloud.h"
#include "kitti/calib.h"
#include "service/metrics.h"
#include "service/model_service.h"

// After Eigen: httplib pulls in <resolv.h>, whose `_res` macro breaks Eigen's headers.
#include <httplib.h>

namespace fs = std::filesystem;
using nlohmann::json;

namespace voxeld::http {

extern const char* kOpenApiYaml;  // openapi/openapi.yaml, embedded at build time

std::string default_model_path() {
  if (const char* env = std::getenv("VOXELD_MODEL")) return env;
  return std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt";
}

namespace {

ErrorType error_type_of(const Error& e) {
  switch (e.kind()) {
    case Error::Kind::InvalidInput: return ErrorType::InvalidRequest;
    case Error::Kind::NotFound: return ErrorType::NotFound;
    case Error::Kind::Unsupported: return ErrorType::Unprocessable;
    case Error::Kind::Io:
    case Error::Kind::Internal: return ErrorType::Internal;
  }
  return ErrorType::Internal;
}

void send_json(httplib::Response& res, int status, const json& body) {
  res.status = status;
  res.set_content(body.dump(2), "application/json");
}

void send_error(httplib::Response& res, ErrorType type, const std::string& message) {
  send_json(res, status_of(type), error_body(type, message));
}

json parse_json_body(const httplib::Request& req) {
  try {
    return json::parse(req.body);
  } catch (const json::exception& e) {
    throw ApiError(ErrorType::InvalidRequest, std::string("body is not valid JSON: ") + e.what());
  }
}

std::string string_field(const json& body, const char* key, bool required) {
  if (!body.contains(key)) {
    if (required) throw ApiError(ErrorType::InvalidRequest, std::string("missing field '") + key + "'");
    return "";
  }
  if (!body[key].is_string())
    throw ApiError(ErrorType::InvalidRequest, std::string("field '") + key + "' must be a string");
  return body[key].get<std::string>();
}

}  // namespace

struct Server::Impl {
  ServeOptions options;
  httplib::Server http;
  service::Metrics metrics;
  service::ModelService models;
  std::vector<fs::path> roots;  // canonical data roots
  std::thread loader;
  int bound_port = 0;

  explicit Impl(const ServeOptions& o) : options(o), models(metrics, o.queue_capacity) {
    for (const std::string& r : o.data_roots) {
      std::error_code ec;
      const fs::path canonical = fs::canonical(r, ec);
      if (ec) throw not_found("--data-root " + r + ": no such directory");
      roots.push_back(canonical);
    }
  }

  // A file named by a client must resolve (symlinks included) to a regular file under a data root.
  std::string checked_path(const std::string& path, const char* field) const {
    if (path.empty()) throw ApiError(ErrorType::InvalidRequest, std::string("field '") + field + "' is empty");
    std::error_code ec;
    const fs::path canonical = fs::weakly_canonical(fs::path(path), ec);
    bool inside = false;
    for (const fs::path& root : roots) {
      const auto rel = canonical.lexically_relative(root);
      if (!rel.empty() && *rel.begin() != "..") inside = true;
    }
    if (ec || !inside) {
      throw ApiError(ErrorType::Forbidden, std::string(field) + " '" + path + "' is outside the server's data roots");
    }
    if (!fs::is_regular_file(canonical, ec))
      throw ApiError(ErrorType::NotFound, std::string(field) + " '" + path + "': no such file");
    return canonical.string();
  }

  void require_key(const httplib::Request& req) const {
    if (options.api_key.empty()) return;
    const std::string header = req.get_header_value("Authorization");
    if (header.rfind("Bearer ", 0) != 0)
      throw ApiError(ErrorType::Authentication, "missing 'Authorization: Bearer <key>'");
    if (header.substr(7) != options.api_key) throw ApiError(ErrorType::Authentication, "wrong API key");
  }

  using Handler = std::function<void(const httplib::Request&, httplib::Response&)>;

  // Every route goes through here: auth and readiness gates, and every exception becomes a JSON error.
  Handler wrap(const std::string& route, bool needs_model, bool changes_state, Handler handler) {
    return [this, route, needs_model, changes_state, handler](const httplib::Request& req, httplib::Response& res) {
      const auto start = std::chrono::steady_clock::now();
      try {
        if (changes_state || options.auth_all) require_key(req);
        if (needs_model && !models.ready())
          throw ApiError(ErrorType::Unavailable, "loading: the model is not ready yet");
        handler(req, res);
      } catch (const ApiError& e) {
        send_error(res, e.type(), e.what());
      } catch (const Error& e) {
        send_error(res, error_type_of(e), e.what());
      } catch (const std::exception& e) {
        send_error(res, ErrorType::Internal, std::string("internal error: ") + e.what());
      } catch (...) {
        send_error(res, ErrorType::Internal, "internal error");
      }
      metrics.count_request(route, res.status,
                            std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
    };
  }

  json model_json(const service::ModelInfo& m) const {
    return {{"path", m.path},
            {"checksum", m.checksum},
            {"config_name", m.config_name},
            {"config", m.config_text},
            {"classes", m.classes},
            {"point_range", m.point_range},
            {"epochs_trained", m.epoch},
            {"notes", m.notes}};
  }

  void detect(const httplib::Request& req, httplib::Response& res) {
    service::DetectJob job;
    const std::string type = req.get_header_value("Content-Type");
    if (req.has_param("score_threshold")) {
      try {
        job.score_threshold = std::stod(req.get_param_value("score_threshold"));
      } catch (const std::exception&) {
        throw ApiError(ErrorType::InvalidRequest, "score_threshold must be a number");
      }
    }
    if (type.rfind("application/octet-stream", 0) == 0) {
      if (req.body.empty()) throw ApiError(ErrorType::InvalidRequest, "empty body: expected a KITTI .bin point cloud");
      job.points = parse_kitti_bin(req.body.data(), req.body.size(), "upload");
      if (req.has_param("calib_path"))
        job.calib = read_calibration(checked_path(req.get_param_value("calib_path"), "calib_path"));
    } else if (type.rfind("multipart/form-data", 0) == 0) {
      if (!req.has_file("cloud"))
        throw ApiError(ErrorType::InvalidRequest, "multipart upload needs a 'cloud' part (.bin)");
      const auto cloud = req.get_file_value("cloud");
      if (cloud.content.empty()) throw ApiError(ErrorType::InvalidRequest, "the 'cloud' part is empty");
      job.points = parse_kitti_bin(cloud.content.data(), cloud.content.size(), "upload '" + cloud.filename + "'");
      if (req.has_file("calib")) job.calib = parse_calibration(req.get_file_value("calib").content, "upload 'calib'");
    } else if (type.rfind("application/json", 0) == 0) {
      const json body = parse_json_body(req);
      if (!body.is_object()) throw ApiError(ErrorType::InvalidRequest, "body must be a JSON object");
      job.points = read_point_cloud(checked_path(string_field(body, "path", true), "path"));
      const std::string calib = string_field(body, "calib_path", false);
      if (!calib.empty()) job.calib = read_calibration(checked_path(calib, "calib_path"));
      if (body.contains("score_threshold")) {
        if (!body["score_threshold"].is_number())
          throw ApiError(ErrorType::InvalidRequest, "score_threshold must be a number");
        job.score_threshold = body["score_threshold"].get<double>();
      }
    } else {
      throw ApiError(
          ErrorType::UnsupportedMediaType,
          "Content-Type '" + type + "': send application/octet-stream, multipart/form-data or application/json");
    }
    if (job.points.rows() > options.max_points) {
      throw ApiError(ErrorType::PayloadTooLarge, "the cloud has " + std::to_string(job.points.rows()) +
                                                     " points, over the limit of " +
                                                     std::to_string(options.max_points));
    }
    const long num_points = static_cast<long>(job.points.rows());
    const std::optional<Calibration> calib = job.calib;
    service::DetectOutcome out = models.submit(std::move(job)).get();
    if (req.get_param_value("format") == "kitti") {
      if (!calib)
        throw ApiError(ErrorType::InvalidRequest, "format=kitti needs a calibration (calib_path or a 'calib' part)");
      res.set_content(format_results(detections_to_kitti(out.detections, *calib, kKittiImageSize)), "text/plain");
      return;
    }
    json body = format::detections_json(out.detections, num_points, out.times, calib ? &*calib : nullptr);
    body["model"] = out.model_checksum;
    send_json(res, 200, body);
  }

  void routes() {
    // The route table: method, path, handler. Public routes need no key even with --auth-all.
    http.Get("/health", wrap("/health", false, false, [](const httplib::Request&, httplib::Response& res) {
               send_json(res, 200, {{"status", "ok"}});  // public: liveness
             }));
    http.Get("/ready", wrap("/ready", false, false, [this](const httplib::Request&, httplib::Response& res) {
               if (!models.ready())
                 throw ApiError(ErrorType::Unavailable, "loading: the model is not ready yet");  // public
               send_json(res, 200, {{"status", "ready"}, {"model", models.info()->checksum}});
             }));
    http.Get("/metrics", wrap("/metrics", false, false, [this](const httplib::Request&, httplib::Response& res) {
               res.set_content(metrics.prometheus_text(), "text/plain; version=0.0.4");
             }));
    http.Get("/openapi.yaml", wrap("/openapi.yaml", false, false, [](const httplib::Request&, httplib::Response& res) {
               res.set_content(kOpenApiYaml, "application/yaml");
             }));
    http.Get("/v1/models/current",
             wrap("/v1/models/current", true, false, [this](const httplib::Request&, httplib::Response& res) {
               send_json(res, 200, model_json(*models.info()));
             }));
    http.Get("/v1/models", wrap("/v1/models", false, false, [this](const httplib::Request&, httplib::Response& res) {
               json list = json::array();
               if (!options.model_dir.empty()) {
                 std::error_code ec;
                 for (const auto& e : fs::directory_iterator(options.model_dir, ec)) {
                   if (e.path().extension() == ".ckpt")
                     list.push_back({{"name", e.path().filename().string()}, {"path", e.path().string()}});
                 }
               }
               const auto current = models.info();
               send_json(res, 200, {{"models", list}, {"current", current ? json(current->path) : json(nullptr)}});
             }));
    http.Post("/v1/models/load",
              wrap("/v1/models/load", false, true, [this](const httplib::Request& req, httplib::Response& res) {
                const json body = parse_json_body(req);
                std::string name = body.is_object() ? string_field(body, "name", false) : "";
                std::string path = body.is_object() ? string_field(body, "path", false) : "";
                if (name.empty() == path.empty())
                  throw ApiError(ErrorType::InvalidRequest, "give exactly one of 'name' or 'path'");
                if (!name.empty()) {
                  if (options.model_dir.empty() || name.find('/') != std::string::npos) {
                    throw ApiError(ErrorType::NotFound, "model '" + name + "' is not in the model directory");
                  }
                  path = (fs::path(options.model_dir) / name).string();
                } else {
                  path = checked_path(path, "path");
                }
                if (!fs::is_regular_file(path))
                  throw ApiError(ErrorType::NotFound, "model '" + path + "': no such checkpoint");
                try {
                  models.load(path);  // the old model serves until this one is loaded and warm
                } catch (const Error& e) {
                  throw ApiError(ErrorType::Unprocessable, e.what());
                }
                send_json(res, 200, model_json(*models.info()));
              }));
    http.Post("/v1/detect", wrap("/v1/detect", true, false,
                                 [this](const httplib::Request& req, httplib::Response& res) { detect(req, res); }));

    // httplib's own answers (unknown route, body over the limit) get the same JSON error body.
    http.set_error_handler([](const httplib::Request& req, httplib::Response& res) {
      if (!res.body.empty()) return;
      if (res.status == 404)
        send_error(res, ErrorType::NotFound, "no route " + req.method + " " + req.path);
      else if (res.status == 413)
        send_error(res, ErrorType::PayloadTooLarge, "body over the server's limit");
      else if (res.status == 405)
        send_json(res, 405, error_body(ErrorType::InvalidRequest, "method not allowed"));
      else
        send_json(res, res.status, error_body(ErrorType::InvalidRequest, "request failed"));
    });
    // The last fail-safe; wrap() already catches everything a handler throws.
    http.set_exception_handler([](const httplib::Request&, httplib::Response& res, std::exception_ptr) {
      send_error(res, ErrorType::Internal, "internal error");
    });
    http.set_payload_max_length(options.max_body_bytes);
    http.set_read_timeout(30, 0);
    http.set_write_timeout(30, 0);
    const int threads = options.http_threads;
    http.new_task_queue = [threads] { return new httplib::ThreadPool(static_cast<size_t>(threads)); };
  }
};

Server::Server(const ServeOptions& options) : impl_(std::make_unique<Impl>(options)) {
  impl_->routes();
}

Server::~Server() {
  if (impl_->loader.joinable()) impl_->loader.join();
}

int Server::port() const {
  return impl_->bound_port;
}

void Server::stop() {
  impl_->http.stop();
}

void Server::run() {
  set_compute_threads(impl_->options.compute_threads);
  const std::string model = impl_->options.model.empty() ? default_model_path() : impl_->options.model;
  impl_->bound_port =
      impl_->options.port == 0
          ? impl_->http.bind_to_any_port(impl_->options.host)
          : (impl_->http.bind_to_port(impl_->options.host, impl_->options.port) ? impl_->options.port : -1);
  if (impl_->bound_port < 0) {
    throw io_error("cannot listen on " + impl_->options.host + ":" + std::to_string(impl_->options.port));
  }
  std::printf("voxeld: listening on http://%s:%d (loading %s)\n", impl_->options.host.c_str(), impl_->bound_port,
              model.c_str());
  std::fflush(stdout);
  impl_->loader = std::thread([this, model] {
    try {
      impl_->models.load(model);
      std::printf("voxeld: ready, serving %s\n", model.c_str());
    } catch (const std::exception& e) {
      std::fprintf(stderr, "voxeld: cannot load model: %s\n", e.what());
    }
    std::fflush(stdout);
  });
  impl_->http.listen_after_bind();
}

}  // namespace voxeld::http
