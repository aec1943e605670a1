#include "http/server.h"

#include <strings.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <new>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <thread>

#include "common/error.h"
#include "common/text.h"
#include "detector/results.h"
#include "format/detections_json.h"
#include "http/openapi_json.h"
#include "http/requests.h"
#include "http/server_impl.h"
#include "io/image_header.h"
#include "io/point_cloud.h"
#include "kitti/calib.h"
#include "render/render.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace voxeld::http {

constexpr size_t kMaxHeaderCount = 100;

extern const char* kOpenApiYaml;  // openapi/openapi.yaml, embedded at build time
extern const char* kDocsHtml;     // server/http/docs.html, embedded at build time

std::string default_model_path() {
  if (const char* env = std::getenv("VOXELD_MODEL")) return env;
  return std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_real_roi_pair.ckpt";
}

std::string default_state_dir() {
  if (const char* env = std::getenv("XDG_STATE_HOME"); env != nullptr && *env != '\0')
    return (fs::path(env) / "voxeld").string();
  if (const char* home = std::getenv("HOME"); home != nullptr && *home != '\0')
    return (fs::path(home) / ".local" / "state" / "voxeld").string();
  return "voxeld-state";
}

namespace {

ErrorType error_type_of(const Error& e) {
  switch (e.kind()) {
    case Error::Kind::InvalidInput: return ErrorType::InvalidRequest;
    case Error::Kind::NotFound: return ErrorType::NotFound;
    case Error::Kind::Unsupported: return ErrorType::Unprocessable;
    case Error::Kind::TooLarge: return ErrorType::PayloadTooLarge;
    case Error::Kind::StorageFull: return ErrorType::InsufficientStorage;
    case Error::Kind::Io:
    case Error::Kind::Internal: return ErrorType::Internal;
  }
  return ErrorType::Internal;
}

void send_error(httplib::Response& res, ErrorType type, const std::string& message, int retry_after_s = 0) {
  if (retry_after_s > 0) res.set_header("Retry-After", std::to_string(retry_after_s));
  send_json(res, status_of(type), error_body(type, message));
}

// The .ckpt files of a model directory, by name (none for an empty dir or one that cannot be read: ec says).
std::vector<fs::path> checkpoints_in(const std::string& dir, std::error_code& ec) {
  std::vector<fs::path> files;
  if (dir.empty()) return files;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.path().extension() == ".ckpt") files.push_back(e.path());
  std::sort(files.begin(), files.end());
  return files;
}

// Content-Length as digits only (httplib reads it with strtoull, which takes "-1" and " 12abc").
std::optional<uint64_t> content_length(const std::string& text) {
  const auto digit = [](char c) { return c >= '0' && c <= '9'; };
  if (text.empty() || text.size() > 19 || !std::all_of(text.begin(), text.end(), digit)) return std::nullopt;
  return std::stoull(text);
}

}  // namespace

void send_json(httplib::Response& res, int status, const json& body) {
  res.status = status;
  // Strings may carry bytes a client sent that are not UTF-8 (echoed in an error): replaced by U+FFFD, never a throw.
  res.set_content(body.dump(2, ' ', false, json::error_handler_t::replace), "application/json");
}

Server::Impl::Impl(const ServeOptions& o)
    : options(o),
      models(metrics, o.queue_capacity, o.max_batch, o.device),
      roots(o.data_roots),
      budget(o.memory_budget_bytes > 0 ? o.memory_budget_bytes : service::default_memory_budget()),
      streams(static_cast<size_t>(std::max(0, o.max_streams)), o.stream_idle_seconds) {
  jobs::JobManagerOptions j;
  j.state_dir = o.state_dir.empty() ? default_state_dir() : o.state_dir;
  j.binary = o.binary;
  j.max_running = o.max_jobs;
  j.max_queued = o.max_queued_jobs;
  j.job_threads = o.job_threads;
  j.device = o.device;
  j.jobs_db = o.jobs_db;
  j.replica_id = o.replica_id;
  j.address = o.host + ":" + std::to_string(o.port);
  j.lease_s = o.job_lease_s;
  // A full state disk must not keep detection down: the server starts without jobs and says so. (A damaged job
  // database is still an error at start: the records it holds must not be silently set aside.)
  try {
    jobs = std::make_unique<jobs::JobManager>(j);
  } catch (const Error& e) {
    if (e.kind() != Error::Kind::StorageFull) throw;
    jobs_error = e.what();
    std::fprintf(stderr, "voxeld: jobs are unavailable, serving detections only: %s\n", e.what());
  }
}

jobs::JobManager& Server::Impl::job_manager() const {
  if (!jobs) throw ApiError(ErrorType::Unavailable, "jobs are unavailable on this server: " + jobs_error);
  return *jobs;
}

void Server::Impl::require_key(const httplib::Request& req) const {
  if (options.api_key.empty()) return;
  // (A header holding a NUL, which this string would end at, was refused before routing.)
  const std::string header = req.get_header_value("Authorization");
  // The scheme is case-insensitive (RFC 9110 11.1): Bearer, bearer, BEARER; then one or more spaces.
  if (header.size() < 7 || strncasecmp(header.c_str(), "bearer ", 7) != 0)
    throw ApiError(ErrorType::Authentication, "missing 'Authorization: Bearer <key>'");
  // Constant time: how long the comparison takes tells nothing about how much of the key matched.
  const std::string given = header.substr(std::min(header.find_first_not_of(' ', 7), header.size()));
  const std::string& key = options.api_key;
  unsigned char diff = given.size() == key.size() ? 0 : 1;
  for (size_t i = 0; i < given.size(); ++i) diff |= static_cast<unsigned char>(given[i] ^ key[i % key.size()]);
  if (diff != 0) throw ApiError(ErrorType::Authentication, "wrong API key");
}

Server::Impl::Handler Server::Impl::wrap(const std::string& route, bool needs_model, Access access, Handler handler) {
  return [this, route, needs_model, access, handler](const httplib::Request& req, httplib::Response& res) {
    handle(route, needs_model, access, req, res, handler, nullptr);
  };
}

void Server::Impl::post(const std::string& pattern, const std::string& route, bool needs_model, Access access,
                        Handler handler) {
  // httplib takes the reading handler for a request with a body and the plain one without (Content-Length: 0).
  http.Post(pattern, wrap(route, needs_model, access, handler));
  http.Post(pattern, [this, route, needs_model, access, handler](const httplib::Request& req, httplib::Response& res,
                                                                 const httplib::ContentReader& reader) {
    handle(route, needs_model, access, req, res, handler, &reader);
  });
}

void Server::Impl::handle(const std::string& route, bool needs_model, Access access, const httplib::Request& req,
                          httplib::Response& res, const Handler& handler, const httplib::ContentReader* body) {
  const auto start = std::chrono::steady_clock::now();
  bool body_read = body == nullptr;
  try {
    if (access == Access::Write || (access == Access::Read && options.auth_all)) require_key(req);
    if (needs_model && !ready()) throw ApiError(ErrorType::Unavailable, "loading: the models are not ready yet");
    if (body != nullptr) {
      // The body and what is parsed from it (a cloud as floats is as large again), held while the handler runs;
      // a chunked body may grow to the limit.
      const std::optional<uint64_t> length = content_length(req.get_header_value("Content-Length"));
      const size_t expected = length ? static_cast<size_t>(*length) : options.max_body_bytes;
      const service::MemoryBudget::Reservation held =
          budget.reserve(2 * expected, "a body of " + std::to_string(expected) + " bytes");
      // httplib's own request of the connection, which it hands on const: its body is the route's to fill.
      httplib::Request& full = const_cast<httplib::Request&>(req);
      read_body(
          full, *body, options.max_body_bytes, [](size_t bytes) { ConnectionGuard::body_received(bytes); },
          FramedServer::body_framing_error);
      body_read = true;
      ConnectionGuard::handling();  // the body is read: no deadline while the handler runs
      handler(full, res);
    } else {
      ConnectionGuard::handling();
      handler(req, res);
    }
  } catch (const ApiError& e) {
    send_error(res, e.type(), e.what(), e.retry_after_s());
  } catch (const jobs::DatabaseUnavailable& e) {
    // The shared job store is down or restarting: detection goes on, job routes answer 503 until it is back.
    send_error(res, ErrorType::Unavailable, e.what(), 5);
  } catch (const Error& e) {
    send_error(res, error_type_of(e), e.what());
  } catch (const fs::filesystem_error& e) {
    // Its message holds the paths it was handed, which may be the server's own: only what failed is said.
    if (e.code() == std::errc::filename_too_long)
      send_error(res, ErrorType::InvalidRequest, "a name in the request is too long for the file system");
    else
      send_error(res, ErrorType::Internal, "file system error: " + e.code().message());
  } catch (const std::bad_alloc&) {
    // Out of memory (or a limit on it): the server goes on, and the client may try again.
    send_error(res, ErrorType::Unavailable, "the server is out of memory for this request; try again", 5);
  } catch (const std::system_error& e) {
    if (e.code() == std::errc::resource_unavailable_try_again || e.code() == std::errc::not_enough_memory)
      send_error(res, ErrorType::Unavailable, "the server cannot start a thread for this request; try again", 5);
    else
      send_error(res, ErrorType::Internal, std::string("internal error: ") + e.what());
  } catch (const std::exception& e) {
    send_error(res, ErrorType::Internal, std::string("internal error: ") + e.what());
  } catch (...) {
    send_error(res, ErrorType::Internal, "internal error");
  }
  // Refused before (or while) its body was read: the rest of it must not be taken for a next request.
  if (!body_read) ConnectionGuard::answer_and_close(res);
  metrics.count_request(route, res.status,
                        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
}

// What was measured of a checkpoint, kept beside it: NAME.metrics (key = value lines, as model/zoo/) and, for a
// train job's checkpoint, the job's epochs.json (training and validation figures an epoch).
json recorded_metrics(const std::string& checkpoint) {
  json out = json::object();
  const fs::path card = fs::path(checkpoint).replace_extension(".metrics");
  std::error_code ec;
  if (fs::is_regular_file(card, ec)) {
    const std::string content = text::read_file(card.string());
    for (std::string_view line : text::split_lines(content)) {
      const size_t eq = line.find('=');
      if (line.empty() || line[0] == '#' || eq == std::string_view::npos) continue;
      const std::string key(text::trim(line.substr(0, eq))), value(text::trim(line.substr(eq + 1)));
      char* end = nullptr;
      const double number = std::strtod(value.c_str(), &end);
      out[key] = (!value.empty() && end == value.c_str() + value.size()) ? json(number) : json(value);
    }
  }
  const fs::path epochs = fs::path(checkpoint).parent_path() / "epochs.json";
  if (fs::is_regular_file(epochs, ec)) {
    try {
      out["epochs"] = json::parse(text::read_file(epochs.string()));
    } catch (const json::exception&) {
      // being rewritten by a running job: left out of this answer
    }
  }
  return out;
}

json Server::Impl::model_json(const service::ModelInfo& m) const {
  return {{"name", m.name},
          {"default", m.is_default},
          {"path", m.path},
          {"checksum", m.checksum},
          {"config_name", m.config_name},
          {"config", m.config_text},
          {"classes", m.classes},
          {"point_range", m.point_range},
          {"surround",
           {{"sectors", kSurroundSectors},
            {"sector_point_range", m.surround.sector_range},
            {"margin_m", m.surround.margin},
            {"full_radius_m", m.surround.full_radius}}},
          {"epochs_trained", m.epoch},
          {"parameters", m.parameters},
          {"ensemble_size", m.ensemble_size},
          {"weight_bytes", m.weight_bytes},
          {"surround_built", m.surround_built},
          {"notes", m.notes},
          {"metrics", recorded_metrics(m.path)}};
}

service::DetectJob Server::Impl::detect_job(DetectRequest& request) const {
  const service::ModelInfo info = models.require(request.model);  // 404 naming the loaded models
  for (const std::string& c : request.classes) {
    if (std::find(info.classes.begin(), info.classes.end(), c) == info.classes.end()) {
      throw ApiError(ErrorType::Unprocessable, "class '" + c + "' is not one model '" + info.name + "' detects (" +
                                                   text::join(info.classes) + ")");
    }
  }
  service::DetectJob job;
  job.model = request.model;
  job.points = std::move(request.cloud.points);
  job.calib = request.cloud.calib;
  job.options.score_threshold = request.score_threshold;
  job.options.nms_iou = request.nms_iou;
  job.options.first_stage_only = request.first_stage_only;
  job.options.test_time_flip = request.test_time_flip;
  job.fov = request.fov;
  job.classes = request.classes;
  return job;
}

void Server::Impl::detect(const httplib::Request& req, httplib::Response& res) {
  DetectRequest request = parse_detect_request(req, request_limits());
  const std::string& image_path = request.cloud.image_path;  // a camera picture needs the frame's image
  const std::optional<std::string>& image_bytes = request.cloud.image_bytes;
  const std::string& format = request.format;
  const std::string& view = request.view;
  const service::ModelInfo info = models.require(request.model);
  service::DetectJob job = detect_job(request);

  const long num_points = static_cast<long>(job.points.rows());
  const std::optional<Calibration> calib = job.calib;
  PointCloud cloud;
  if (format == "png") cloud = job.points;
  service::DetectOutcome out = models.submit(std::move(job)).get();
  res.set_header("X-Voxeld-Model", out.model_checksum);
  res.set_header("X-Voxeld-Model-Name", out.model_name);
  if (format == "kitti") {
    res.set_content(format_results(detections_to_kitti(out.detections, *calib, kKittiImageSize)), "text/plain");
    return;
  }
  if (format == "png") {
    std::vector<DrawBox> boxes;
    for (const Detection& d : out.detections) boxes.push_back({d.box, d.label, d.score, BoxStyle::Prediction});
    std::vector<unsigned char> png;
    if (view == "bev") {
      // fov=full: all around the sensor, as far as the sectors reach.
      const BevOptions bev =
          request.fov == FieldOfView::Full ? bev_all_around(info.surround.full_radius) : BevOptions{};
      png = render_bev_png(cloud, boxes, bev);
    } else {
      // The decoded picture, its drawn copy and the PNG written from it: about 16 bytes a pixel while it renders.
      const ImageSize size = image_bytes
                                 ? image_size_from_header(*image_bytes, "upload 'image'")
                                 : image_size_from_header(text::read_file_head(image_path, 1 << 16), "image_path");
      const service::MemoryBudget::Reservation held =
          budget.reserve(static_cast<size_t>(size.width) * static_cast<size_t>(size.height) * 16,
                         "a camera picture of " + std::to_string(size.width) + " x " + std::to_string(size.height));
      if (image_bytes) {
        // The renderer reads images from files: an uploaded one goes through a private temporary file.
        char name[] = "/tmp/voxeld-image-XXXXXX";
        const int fd = mkstemp(name);
        if (fd < 0) throw io_error("cannot create a temporary file for the image");
        const bool written =
            write(fd, image_bytes->data(), image_bytes->size()) == static_cast<ssize_t>(image_bytes->size());
        close(fd);
        try {
          if (!written) throw io_error("cannot write the uploaded image");
          png = render_camera_png(name, &cloud, boxes, *calib);
        } catch (...) {
          unlink(name);
          throw;
        }
        unlink(name);
      } else {
        png = render_camera_png(image_path, &cloud, boxes, *calib);
      }
    }
    res.set_content(std::string(png.begin(), png.end()), "image/png");
    return;
  }
  json result = format::detections_json(out.detections, num_points, out.times, calib ? &*calib : nullptr, std::nullopt,
                                        request.fov);
  result["model"] = out.model_checksum;
  result["model_name"] = out.model_name;
  result["batch_size"] = out.batch_size;
  send_json(res, 200, result);
}

void Server::Impl::routes() {
  // The route table: method, path, handler. Public routes need no key even with --auth-all.
  http.Get("/health", wrap("/health", false, Access::Public, [](const httplib::Request&, httplib::Response& res) {
             send_json(res, 200, {{"status", "ok"}});  // public: liveness
           }));
  http.Get("/ready", wrap("/ready", false, Access::Public, [this](const httplib::Request&, httplib::Response& res) {
             if (!ready()) throw ApiError(ErrorType::Unavailable, "loading: the models are not ready yet");
             json names = json::array();
             for (const service::ModelInfo& m : models.list()) names.push_back(m.name);
             json answer = {{"status", "ready"}, {"model", models.info()->checksum}, {"models", names}};
             answer["jobs"] = jobs ? json("available") : json("unavailable: " + jobs_error);
             send_json(res, 200, answer);
           }));
  http.Get("/metrics", wrap("/metrics", false, Access::Read, [this](const httplib::Request&, httplib::Response& res) {
             std::string text = metrics.prometheus_text();
             text +=
                 "# HELP voxeld_memory_budget_bytes What requests may hold at once (--memory-budget-mb).\n"
                 "# TYPE voxeld_memory_budget_bytes gauge\nvoxeld_memory_budget_bytes " +
                 std::to_string(budget.total()) +
                 "\n# HELP voxeld_memory_reserved_bytes What requests hold now of the memory budget.\n"
                 "# TYPE voxeld_memory_reserved_bytes gauge\nvoxeld_memory_reserved_bytes " +
                 std::to_string(budget.in_use()) + "\n";
             text += "# HELP voxeld_jobs Jobs by state.\n# TYPE voxeld_jobs gauge\n";
             if (jobs)
               for (const auto& [state, n] : jobs->count_by_state())
                 text += "voxeld_jobs{state=\"" + state + "\"} " + std::to_string(n) + "\n";
             res.set_content(text, "text/plain; version=0.0.4");
           }));
  http.Get("/openapi.yaml",
           wrap("/openapi.yaml", false, Access::Read, [](const httplib::Request&, httplib::Response& res) {
             res.set_content(kOpenApiYaml, "application/yaml");
           }));
  http.Get("/openapi.json",
           wrap("/openapi.json", false, Access::Read, [](const httplib::Request&, httplib::Response& res) {
             send_json(res, 200, openapi_json(kOpenApiYaml));
           }));
  http.Get("/docs", wrap("/docs", false, Access::Read, [](const httplib::Request&, httplib::Response& res) {
             res.set_content(kDocsHtml, "text/html; charset=utf-8");
           }));
  http.Get("/v1/models/current",
           wrap("/v1/models/current", true, Access::Read, [this](const httplib::Request&, httplib::Response& res) {
             send_json(res, 200, model_json(*models.info()));  // the default model
           }));
  http.Get("/v1/models",
           wrap("/v1/models", false, Access::Read, [this](const httplib::Request&, httplib::Response& res) {
             json served = json::array();
             for (const service::ModelInfo& m : models.list()) served.push_back(model_json(m));
             json available = json::array();
             std::error_code ec;
             for (const fs::path& p : checkpoints_in(options.model_dir, ec)) {
               available.push_back({{"name", p.filename().string()},
                                    {"path", p.string()},
                                    {"bytes", static_cast<long>(fs::file_size(p, ec))}});
             }
             const std::string default_name = models.default_name();
             send_json(res, 200,
                       {{"models", served},
                        {"default", default_name.empty() ? json(nullptr) : json(default_name)},
                        {"available", available}});
           }));
  http.Get(R"(/v1/models/([A-Za-z0-9._-]+))",
           wrap("/v1/models/{name}", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
             send_json(res, 200, model_json(models.require(req.matches[1])));
           }));
  http.Delete(
      R"(/v1/models/([A-Za-z0-9._-]+))",
      wrap("/v1/models/{name}", false, Access::Write, [this](const httplib::Request& req, httplib::Response& res) {
        const std::string name = req.matches[1];
        models.unload(name);  // requests already queued for it are still answered
        send_json(res, 200, {{"unloaded", name}, {"default", models.default_name()}});
      }));
  post("/v1/models/load", "/v1/models/load", false, Access::Write,
       [this](const httplib::Request& req, httplib::Response& res) {
         const json body = parse_json_body(req);
         if (!body.is_object()) throw ApiError(ErrorType::InvalidRequest, "body must be a JSON object");
         for (const auto& [key, value] : body.items()) {
           if (key != "name" && key != "path" && key != "job" && key != "model" && key != "default")
             throw ApiError(ErrorType::InvalidRequest,
                            "unknown field '" + key + "' (known: name, path, job, model, default)");
         }
         const int given = body.contains("name") + body.contains("path") + body.contains("job");
         if (given != 1) throw ApiError(ErrorType::InvalidRequest, "give exactly one of 'name', 'path' or 'job'");
         std::string path, stem;
         if (body.contains("job")) {
           if (!body["job"].is_number_integer())
             throw ApiError(ErrorType::InvalidRequest, "field 'job' must be a job id");
           path = job_checkpoint(body["job"].get<long>());
           stem = "job-" + std::to_string(body["job"].get<long>());
         } else if (body.contains("name")) {
           path = model_dir_file(options.model_dir, string_field(body, "name", true));
           stem = fs::path(path).stem().string();
         } else {
           path = roots.file(string_field(body, "path", true), "path");
           stem = fs::path(path).stem().string();
         }
         bool make_default = false;
         if (body.contains("default")) {
           if (!body["default"].is_boolean())
             throw ApiError(ErrorType::InvalidRequest, "field 'default' must be true or false");
           make_default = body["default"].get<bool>();
         }
         // Served under 'model'; without it the default model is replaced (a server of one model swaps it).
         std::string name = body.contains("model") ? string_field(body, "model", true) : models.default_name();
         if (name.empty() && !body.contains("model")) name = stem;  // nothing loaded yet
         service::check_model_name(name);                           // an empty 'model' too
         // 15-58 MB each in memory: one more than --max-models is refused (a name already served is replaced).
         const std::vector<service::ModelInfo> served = models.list();
         if (static_cast<int>(served.size()) >= options.max_models &&
             std::none_of(served.begin(), served.end(), [&](const service::ModelInfo& m) { return m.name == name; }))
           throw ApiError(ErrorType::Conflict, std::to_string(served.size()) +
                                                   " models are served, the server's limit (--max-models " +
                                                   std::to_string(options.max_models) + "): unload one first");
         // While it loads: the file's bytes as checked, LibTorch's copy, and float16 weights widened to float32.
         std::error_code size_ec;
         const uintmax_t file_bytes = fs::file_size(path, size_ec);
         const service::MemoryBudget::Reservation held =
             budget.reserve(size_ec ? 0 : static_cast<size_t>(file_bytes) * 4,
                            "loading a checkpoint of " + std::to_string(file_bytes) + " bytes");
         try {
           // Requests to this name and the others are answered meanwhile; this one serves once loaded and warm.
           send_json(res, 200, model_json(models.load(name, path, make_default)));
         } catch (const Error& e) {
           throw ApiError(ErrorType::Unprocessable, e.what());
         }
       });
  post("/v1/detect", "/v1/detect", true, Access::Read,
       [this](const httplib::Request& req, httplib::Response& res) { detect(req, res); });
  job_routes();
  stream_routes();
  viewer_routes();
  // Last: a POST to no route is answered without reading its body (httplib would read a chunked one to its end).
  http.Post(".*", [](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader&) {
    send_error(res, ErrorType::NotFound, "no route POST " + req.path);
    ConnectionGuard::answer_and_close(res);
  });

  // httplib's own answers (unknown route, body over the limit) get the same JSON error body.
  http.set_error_handler([](const httplib::Request& req, httplib::Response& res) {
    if (!res.body.empty()) return;
    if (res.status == 404)
      send_error(res, ErrorType::NotFound, "no route " + req.method + " " + req.path);
    else if (res.status == 414)
      send_error(res, ErrorType::UriTooLong,
                 "the request line is over the HTTP library's limit of " +
                     std::to_string(CPPHTTPLIB_REQUEST_URI_MAX_LENGTH) + " bytes: send long values in a JSON body");
    else if (res.status == 413)
      send_error(res, ErrorType::PayloadTooLarge, "body over the server's limit (--max-body-mb)");
    else if (res.status == 405)
      send_json(res, 405, error_body(ErrorType::InvalidRequest, "method not allowed"));
    else if (res.status == 400)
      send_json(res, 400,
                error_body(ErrorType::InvalidRequest,
                           "malformed HTTP request (a POST without a body needs 'Content-Length: 0'; curl: -d '')"));
    else
      send_json(res, res.status, error_body(ErrorType::InvalidRequest, "request failed"));
  });
  // The last fail-safe; wrap() already catches everything a handler throws.
  http.set_exception_handler([](const httplib::Request&, httplib::Response& res, std::exception_ptr) {
    send_error(res, ErrorType::Internal, "internal error");
  });
  http.set_payload_max_length(options.max_body_bytes);
  // Without TCP_NODELAY a response's last segment waits for the client's delayed ACK (~40 ms a request).
  http.set_tcp_nodelay(true);
  // SO_REUSEADDR only: httplib's default adds SO_REUSEPORT, so a second server on the same port started and took
  // half of its requests silently. Now it fails to bind.
  http.set_socket_options([](socket_t sock) {
    int yes = 1;
    setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof(yes));
  });
  http.set_read_timeout(30, 0);
  http.set_write_timeout(30, 0);
  // A thread for every connection and deadlines by phase (http/connection_guard.h): slow or idle clients cannot
  // hold the threads that /health, /ready and detection need.
  ConnectionGuardOptions guard;
  guard.min_threads = options.http_threads;
  guard.max_connections = options.max_connections;
  guard.header_seconds = options.header_timeout_s;
  guard.max_header_bytes = options.max_header_bytes;
  http.new_task_queue = [this, guard] { return new ConnectionGuard(guard, [this] { return bound_port; }); };
  http.set_keep_alive_timeout(5);
  http.set_keep_alive_max_count(100);
  http.set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) {
    FramedServer::request_routed();
    // Everything decided from the headers alone, before any of a body is read; a refused request's body is never
    // read, so its connection closes after the answer.
    const auto refuse = [&res](ErrorType type, const std::string& message) {
      send_error(res, type, message);
      ConnectionGuard::answer_and_close(res);
      return httplib::Server::HandlerResponse::Handled;
    };
    size_t header_bytes = req.method.size() + req.target.size() + req.version.size() + 4;
    for (const auto& [name, value] : req.headers) {
      // httplib hands values on as C strings, which end at a NUL: "Bearer KEY\0junk" would read as "Bearer KEY".
      if (name.find('\0') != std::string::npos || value.find('\0') != std::string::npos)
        return refuse(ErrorType::InvalidRequest, "header '" + name.substr(0, name.find('\0')) + "' holds a NUL byte");
      header_bytes += name.size() + value.size() + 4;
    }
    // What the watchdog's byte count lets through still has a bound of its own (a 431, as RFC 6585 says).
    if (req.headers.size() > kMaxHeaderCount)
      return refuse(ErrorType::HeadersTooLarge, std::to_string(req.headers.size()) + " headers, over the limit of " +
                                                    std::to_string(kMaxHeaderCount));
    if (header_bytes > options.max_header_bytes)
      return refuse(ErrorType::HeadersTooLarge, "the request line and headers are " + std::to_string(header_bytes) +
                                                    " bytes, over the limit of " +
                                                    std::to_string(options.max_header_bytes));
    // Two lengths or two codings: httplib takes the first, a proxy in front may take the other, and the rest of the
    // body would be read as a request of its own (request smuggling). Refused, and the connection closed.
    for (const char* framing : {"Content-Length", "Transfer-Encoding"}) {
      if (req.get_header_value_count(framing) > 1)
        return refuse(ErrorType::InvalidRequest, std::string("two '") + framing + "' headers in one request");
    }
    const bool has_length = req.has_header("Content-Length"), has_encoding = req.has_header("Transfer-Encoding");
    const std::string encoding = req.get_header_value("Transfer-Encoding");
    // httplib decodes exactly "chunked"; any other coding it would read until the client closes.
    if (has_encoding && strcasecmp(encoding.c_str(), "chunked") != 0)
      return refuse(ErrorType::InvalidRequest, "Transfer-Encoding '" + encoding + "': only chunked is supported");
    if (has_encoding && has_length)
      return refuse(ErrorType::InvalidRequest, "give either Content-Length or Transfer-Encoding, not both");
    std::optional<uint64_t> length = 0;
    if (has_length) length = content_length(req.get_header_value("Content-Length"));
    if (!length) return refuse(ErrorType::InvalidRequest, "Content-Length must be a number of bytes");
    const bool body = has_encoding || *length > 0;
    if (body && req.method != "POST")
      return refuse(ErrorType::InvalidRequest, "a " + req.method + " request takes no body");
    // httplib reads a POST without Content-Length or chunking until the client closes or its read timeout (30 s)
    // ends; HTTP/1.1 gives such a request no body, so it is answered at once.
    if (req.method == "POST" && !has_length && !has_encoding)
      return refuse(ErrorType::InvalidRequest,
                    "a POST needs 'Content-Length' (0 for no body) or 'Transfer-Encoding: chunked'");
    // A length the limit cannot take is refused now, not after reading it (httplib read and dropped it all).
    if (*length > options.max_body_bytes)
      return refuse(ErrorType::PayloadTooLarge, "a body of " + std::to_string(*length) +
                                                    " bytes is over the server's limit of " +
                                                    std::to_string(options.max_body_bytes) + " (--max-body-mb)");
    if (has_encoding) FramedServer::expect_chunked_body();
    ConnectionGuard::headers_read(body);
    return httplib::Server::HandlerResponse::Unhandled;
  });
  http.set_post_routing_handler(
      [](const httplib::Request&, httplib::Response& res) { ConnectionGuard::answered(res.body.size()); });
}

Server::Server(const ServeOptions& options) : impl_(std::make_unique<Impl>(options)) {
  impl_->routes();
}

Server::~Server() {
  if (impl_->loader.joinable()) impl_->loader.join();
  if (impl_->jobs) impl_->jobs->shutdown();  // running jobs stop at a checkpoint and show as interrupted
}

int Server::port() const {
  return impl_->bound_port;
}

void Server::stop() {
  impl_->http.stop();
}

std::vector<std::pair<std::string, std::string>> Server::Impl::startup_models(std::string* default_name) const {
  std::vector<std::pair<std::string, std::string>> out;
  for (const std::string& spec : options.models) {
    auto named = service::parse_model_spec(spec);
    for (const auto& [name, path] : out)
      if (name == named.first) throw invalid_input("--model: two models named '" + name + "'");
    out.push_back(std::move(named));
  }
  if (out.empty() && !options.model_dir.empty()) {
    std::error_code ec;
    const std::vector<fs::path> files = checkpoints_in(options.model_dir, ec);
    if (ec) throw io_error("--model-dir " + options.model_dir + ": " + ec.message());
    for (const fs::path& p : files) {
      const std::string name = p.stem().string();
      try {
        service::check_model_name(name);
      } catch (const Error& e) {
        std::fprintf(stderr, "voxeld: --model-dir: %s left out (%s)\n", p.filename().c_str(), e.what());
        continue;
      }
      out.emplace_back(name, p.string());
    }
  }
  if (out.empty()) out.emplace_back(fs::path(default_model_path()).stem().string(), default_model_path());
  *default_name = options.default_model;
  if (default_name->empty()) {
    // The first named; from a model directory, the built-in default's name where it is there.
    *default_name = out.front().first;
    const std::string builtin = fs::path(default_model_path()).stem().string();
    if (options.models.empty())
      for (const auto& [name, path] : out)
        if (name == builtin) *default_name = name;
  }
  if (std::none_of(out.begin(), out.end(), [&](const auto& m) { return m.first == *default_name; }))
    throw invalid_input("--default-model '" + *default_name + "' is none of the models served");
  return out;
}

void Server::run() {
  set_compute_threads(impl_->options.compute_threads);
  std::string default_name;
  const auto startup = impl_->startup_models(&default_name);  // a bad --model is an error before binding
  impl_->bound_port =
      impl_->options.port == 0
          ? impl_->http.bind_to_any_port(impl_->options.host)
          : (impl_->http.bind_to_port(impl_->options.host, impl_->options.port) ? impl_->options.port : -1);
  if (impl_->bound_port < 0) {
    throw io_error("cannot listen on " + impl_->options.host + ":" + std::to_string(impl_->options.port));
  }
  std::string loading;
  for (const auto& [name, path] : startup) loading += (loading.empty() ? "" : ", ") + name + "=" + path;
  std::printf("voxeld: listening on http://%s:%d (loading %s)\n", impl_->options.host.c_str(), impl_->bound_port,
              loading.c_str());
  std::fflush(stdout);
  impl_->loader = std::thread([this, startup, default_name] {
    for (const auto& [name, path] : startup) {
      try {
        impl_->models.load(name, path, name == default_name);
        std::printf("voxeld: loaded %s (%s)\n", name.c_str(), path.c_str());
      } catch (const std::exception& e) {
        std::fprintf(stderr, "voxeld: cannot load model %s: %s\n", name.c_str(), e.what());
      }
      std::fflush(stdout);
    }
    impl_->started = true;
    if (impl_->models.ready()) std::printf("voxeld: ready, default model %s\n", impl_->models.default_name().c_str());
    std::fflush(stdout);
  });
  impl_->http.listen_after_bind();
}

}  // namespace voxeld::http
