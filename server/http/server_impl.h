// The server's state and route helpers, shared by server.cpp (health, models, detection, contract, docs) and
// job_routes.cpp (training and evaluation jobs). Internal to server/http.
#pragma once

#include <atomic>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>

#include "http/api_error.h"
#include "http/data_roots.h"
#include "http/requests.h"
#include "http/server.h"
#include "io/point_cloud.h"
#include "jobs/job_manager.h"
#include "kitti/calib.h"
#include "service/memory_budget.h"
#include "service/metrics.h"
#include "service/model_service.h"
#include "service/stream_registry.h"

// After Eigen (pulled in above): httplib includes <resolv.h>, whose `_res` macro breaks Eigen's headers.
#include <httplib.h>

#include "http/connection_guard.h"  // (includes httplib too)
#include "http/framed_server.h"

namespace voxeld::http {

void send_json(httplib::Response& res, int status, const nlohmann::json& body);

struct Server::Impl {
  ServeOptions options;
  FramedServer http;  // httplib's, over a stream of voxeld's (pipelining, chunk framing)
  service::Metrics metrics;
  service::ModelService models;
  DataRoots roots;
  std::unique_ptr<jobs::JobManager> jobs;  // null where the state directory could not be opened (jobs_error says)
  std::string jobs_error;
  // The job manager, or ApiError 503 naming why jobs are unavailable (the server serves detections without them).
  jobs::JobManager& job_manager() const;
  std::thread loader;
  std::atomic<bool> started{false};  // every model named at start has been loaded (or failed)
  int bound_port = 0;
  service::MemoryBudget budget;
  std::atomic<int> event_streams{0};
  service::StreamRegistry
      streams;  // tracking streams (/v1/streams)  // /v1/jobs/{id}/events open now (at most options.max_event_streams)

  explicit Impl(const ServeOptions& o);

  using Handler = std::function<void(const httplib::Request&, httplib::Response&)>;
  // Who may call a route: anyone (liveness, readiness), readers (the key only with --auth-all), writers (the key
  // whenever the server has one).
  enum class Access { Public, Read, Write };
  // Every route goes through here: auth and readiness gates, and every exception becomes a JSON error.
  Handler wrap(const std::string& route, bool needs_model, Access access, Handler handler);
  // A POST route: its body is read by the route itself (http/requests.h read_body: --max-body-mb as it arrives,
  // chunked or not, and the connection's deadline following what arrives), after the auth and readiness gates, so
  // a client without the key or a server still loading takes in nothing; a body left unread closes the connection.
  void post(const std::string& pattern, const std::string& route, bool needs_model, Access access, Handler handler);
  // wrap()'s and post()'s one body; body is null for a request without one (or whose body httplib has read).
  void handle(const std::string& route, bool needs_model, Access access, const httplib::Request& req,
              httplib::Response& res, const Handler& handler, const httplib::ContentReader* body);
  void require_key(const httplib::Request& req) const;

  void routes();
  void job_routes();
  void viewer_routes();
  RequestLimits request_limits() const { return {options.max_points, &roots}; }
  void detect(const httplib::Request& req, httplib::Response& res);
  // The detection request as a queue job for its model: 404 for an unknown model, 422 for a class it lacks.
  service::DetectJob detect_job(DetectRequest& request) const;
  void stream_routes();
  void stream_frame(const httplib::Request& req, httplib::Response& res);
  nlohmann::json model_json(const service::ModelInfo& m) const;
  bool ready() const { return started && models.ready(); }
  // The models to load at start, (name, path), and which is the default (ServeOptions::models).
  std::vector<std::pair<std::string, std::string>> startup_models(std::string* default_name) const;
  jobs::SpecContext spec_context() const;
  long job_id(const httplib::Request& req) const;  // from the route's (\d+), 404 when unknown
  std::string job_checkpoint(long id) const;       // a succeeded train job's checkpoint (404 / 409 otherwise)
};

}  // namespace voxeld::http
