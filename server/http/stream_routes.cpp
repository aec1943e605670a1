// Tracking streams: POST /v1/streams/{name}/frames detects a scan as /v1/detect does and answers its detections
// with the ids, velocities, ages and hits of the stream's tracks; GET /v1/streams lists the streams, GET
// /v1/streams/{name} reads one's tracks, DELETE /v1/streams/{name} ends it.
#include <chrono>

#include "common/error.h"
#include "format/detections_json.h"
#include "geometry/registration.h"
#include "http/server_impl.h"

namespace voxeld::http {
namespace {

using nlohmann::json;

constexpr double kFrameWaitSeconds = 30;  // a frame waits this long at most for the stream's previous one

// A stream's name is a path segment: the model names' rules.
void check_stream_name(const std::string& name) {
  try {
    service::check_model_name(name);
  } catch (const Error& e) {
    std::string message = e.what();
    const std::string model = "model name";
    if (message.rfind(model, 0) == 0) message = "stream name" + message.substr(model.size());
    throw ApiError(ErrorType::InvalidRequest, message);
  }
}

json vector_json(const Eigen::Vector3d& v) {
  return json::array({v.x(), v.y(), v.z()});
}

json options_json(const service::StreamOptions& o) {
  const TrackerOptions& t = o.tracker;
  return {{"association", t.association}, {"max_misses", t.max_misses}, {"min_hits", t.min_hits},
          {"birth_score", t.birth_score}, {"min_score", t.min_score},   {"max_tracks", t.max_tracks},
          {"ego_motion", o.ego_motion}};
}

json summary_json(const service::StreamSummary& s) {
  return {{"name", s.name},
          {"frames", s.frames},
          {"tracks", s.tracks},
          {"idle_seconds", s.idle_seconds},
          {"model", s.model},
          {"state_bytes", s.state_bytes},
          {"registration_failures", s.registration_failures},
          {"tracker", options_json(s.options)}};
}

}  // namespace

void Server::Impl::stream_frame(const httplib::Request& req, httplib::Response& res) {
  const std::string name = req.matches[1];
  check_stream_name(name);
  DetectRequest request = parse_detect_request(req, request_limits());
  if (request.format != "json") throw ApiError(ErrorType::InvalidRequest, "a stream answers JSON: format must be json");
  const StreamFrameRequest frame = parse_stream_frame(req, request.cloud);
  service::DetectJob job = detect_job(request);  // 404 / 422 before the stream is touched
  const std::shared_ptr<service::Stream> stream = streams.open(name, frame.options);
  std::unique_lock<std::timed_mutex> turn(stream->frames, std::defer_lock);
  if (!turn.try_lock_for(std::chrono::duration<double>(kFrameWaitSeconds)))
    throw ApiError(ErrorType::Unavailable, "stream '" + name + "' is still busy with an earlier frame", 1);
  // In order: a timestamp that does not follow the stream's last is refused before anything is detected.
  if (frame.timestamp && stream->tracker.last_timestamp() && *frame.timestamp <= *stream->tracker.last_timestamp())
    throw ApiError(ErrorType::Conflict,
                   "timestamp " + std::to_string(*frame.timestamp) + " is not after the stream's last frame (" +
                       std::to_string(*stream->tracker.last_timestamp()) + "): frames of a stream come in order");
  const long num_points = static_cast<long>(job.points.rows());
  const std::optional<Calibration> calib = job.calib;
  PointCloud scan;
  service::MemoryBudget::Reservation scan_held;  // reserved before anything changes: a 503 leaves the stream as it was
  if (stream->options.ego_motion == "icp") {
    scan = job.points;
    scan_held = budget.reserve(static_cast<size_t>(scan.size()) * sizeof(float),
                               "stream '" + name + "' keeping its last scan for ICP");
  }
  service::DetectOutcome out = models.submit(std::move(job)).get();

  std::optional<Eigen::Isometry3d> pose = frame.pose;
  if (stream->options.ego_motion == "icp") {
    if (stream->previous.rows() > 0) {
      // A scan ICP cannot lay onto the last (too little above the ground, no convergence) keeps the last step:
      // the vehicle is taken to move on as it did.
      try {
        const ScanRegistration r = register_scans(stream->previous, scan, stream->step);
        if (r.converged) stream->step = r.motion;
      } catch (const Error&) {
        ++stream->registration_failures;
      }
      stream->pose = stream->pose * stream->step;
    }
    stream->previous_held = std::move(scan_held);  // the old scan's bytes go back
    stream->previous = std::move(scan);
    pose = stream->pose;
  }
  std::vector<TrackedDetection> tracked;
  try {
    tracked = stream->tracker.update(out.detections, frame.timestamp, pose);
  } catch (const Error& e) {
    throw ApiError(ErrorType::Conflict, e.what());
  }
  stream->last_pose = pose.value_or(Eigen::Isometry3d::Identity());
  ++stream->frame_count;
  stream->model = out.model_name;
  stream->last_used = std::chrono::steady_clock::now();

  json result = format::detections_json(out.detections, num_points, out.times, calib ? &*calib : nullptr, std::nullopt,
                                        request.fov);
  json& list = result["detections"];
  for (size_t i = 0; i < tracked.size() && i < list.size(); ++i) {
    const TrackedDetection& t = tracked[i];
    json& d = list[i];
    if (t.track_id < 0) {
      d["track_id"] = nullptr;
      continue;
    }
    d["track_id"] = t.track_id;
    d["velocity"] = vector_json(t.velocity);
    d["age"] = t.age;
    d["hits"] = t.hits;
    d["confirmed"] = t.confirmed;
  }
  result["model"] = out.model_checksum;
  result["model_name"] = out.model_name;
  result["stream"] = {{"name", name}, {"frame", stream->frame_count}, {"tracks", stream->tracker.tracks().size()}};
  res.set_header("X-Voxeld-Model", out.model_checksum);
  res.set_header("X-Voxeld-Model-Name", out.model_name);
  send_json(res, 200, result);
}

void Server::Impl::stream_routes() {
  post(R"(/v1/streams/([A-Za-z0-9._-]+)/frames)", "/v1/streams/{name}/frames", true, Access::Read,
       [this](const httplib::Request& req, httplib::Response& res) { stream_frame(req, res); });
  http.Get("/v1/streams",
           wrap("/v1/streams", false, Access::Read, [this](const httplib::Request&, httplib::Response& res) {
             json list = json::array();
             for (const service::StreamSummary& s : streams.list()) list.push_back(summary_json(s));
             send_json(
                 res, 200,
                 {{"streams", list}, {"max_streams", streams.max_streams()}, {"idle_seconds", streams.idle_seconds()}});
           }));
  http.Get(R"(/v1/streams/([A-Za-z0-9._-]+))",
           wrap("/v1/streams/{name}", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
             const std::string name = req.matches[1];
             const std::shared_ptr<service::Stream> s = streams.find(name);
             if (!s) throw ApiError(ErrorType::NotFound, "no stream '" + name + "' (it may have idled out)");
             std::lock_guard<std::timed_mutex> between_frames(s->frames);
             json answer = summary_json(streams.summary(*s));
             json tracks = json::array();
             const Eigen::Matrix3d to_sensor = s->last_pose.linear().transpose();
             for (const Track& t : s->tracker.tracks()) {
               tracks.push_back({{"id", t.id},
                                 {"label", t.label},
                                 {"box", track_box(t, s->last_pose).as_array()},
                                 {"velocity", vector_json(to_sensor * t.state.segment<3>(7))},
                                 {"age", t.age},
                                 {"hits", t.hits},
                                 {"misses", t.misses},
                                 {"score", t.score},
                                 {"confirmed", t.confirmed}});
             }
             answer["tracks"] = tracks;
             send_json(res, 200, answer);
           }));
  http.Delete(
      R"(/v1/streams/([A-Za-z0-9._-]+))",
      // Whoever may send a stream frames may end it (the key only with --auth-all, as for its frames).
      wrap("/v1/streams/{name}", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
        const std::string name = req.matches[1];
        if (!streams.remove(name)) throw ApiError(ErrorType::NotFound, "no stream '" + name + "'");
        send_json(res, 200, {{"deleted", name}});
      }));
}

}  // namespace voxeld::http
