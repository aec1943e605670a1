// Training and evaluation jobs over HTTP: submit, list, show, cancel, resume, the progress stream (server-sent
// events), logs and artifacts. The jobs themselves run in child processes (jobs/job_manager.h).
#include <charconv>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <thread>

#include "http/server_impl.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace voxeld::http {

namespace {

std::string read_binary(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

std::string content_type_of(const fs::path& p) {
  const std::string ext = p.extension().string();
  if (ext == ".png") return "image/png";
  if (ext == ".json") return "application/json";
  if (ext == ".csv") return "text/csv";
  if (ext == ".txt" || ext == ".log") return "text/plain";
  return "application/octet-stream";
}

bool hidden_artifact(const fs::path& rel) {
  // Generated datasets are inputs, not results: thousands of files, left out of the listing.
  return rel.begin()->string().rfind("synthkitti_", 0) == 0;
}

}  // namespace

jobs::SpecContext Server::Impl::spec_context() const {
  jobs::SpecContext c;
  c.data_roots = &roots;
  c.model_dir = options.model_dir;
  const auto current = models.info();
  c.current_model = current ? fs::absolute(current->path).lexically_normal().string() : "";  // steps run elsewhere
  c.job_checkpoint = [this](long id) { return job_checkpoint(id); };
  c.served_checkpoint = [this](const std::string& name) {
    return fs::absolute(models.require(name).path).lexically_normal().string();
  };
  return c;
}

long Server::Impl::job_id(const httplib::Request& req) const {
  const std::string text = req.matches[1];  // digits only (the route's pattern), but maybe past a long's range
  long id = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), id);
  if (ec != std::errc() || end != text.data() + text.size() || !job_manager().get(id))
    throw ApiError(ErrorType::NotFound, "no job " + text);
  return id;
}

std::string Server::Impl::job_checkpoint(long id) const {
  const auto r = job_manager().get(id);
  if (!r) throw ApiError(ErrorType::NotFound, "no job " + std::to_string(id));
  if (r->kind != "train") throw ApiError(ErrorType::Conflict, "job " + std::to_string(id) + " is not a train job");
  if (r->state != jobs::JobState::Succeeded) {
    throw ApiError(ErrorType::Conflict, "job " + std::to_string(id) + " is " + jobs::state_name(r->state) +
                                            "; its checkpoint is final only when it has succeeded");
  }
  const std::string path = jobs::train_checkpoint(job_manager().job_dir(id));
  if (!fs::is_regular_file(path))
    throw ApiError(ErrorType::NotFound, "job " + std::to_string(id) + " left no checkpoint");
  return path;
}

void Server::Impl::job_routes() {
  post("/v1/jobs", "/v1/jobs", false, Access::Write, [this](const httplib::Request& req, httplib::Response& res) {
    job_manager().require_queue_room();  // before the request's checkpoints are read
    const json request = jobs::normalise_job_request(parse_json_body(req), spec_context());
    const jobs::JobRecord r = job_manager().submit(request);
    res.set_header("Location", "/v1/jobs/" + std::to_string(r.id));
    send_json(res, 201, job_manager().view(r, false));
  });
  http.Get("/v1/jobs",
           wrap("/v1/jobs", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
             std::optional<jobs::JobState> state;
             if (req.has_param("state")) {
               state = jobs::parse_state(req.get_param_value("state"));
               if (!state)
                 throw ApiError(ErrorType::InvalidRequest,
                                "state must be queued, running, succeeded, failed, cancelled or interrupted");
             }
             json list = json::array();
             for (const jobs::JobRecord& r : job_manager().list(state)) list.push_back(job_manager().view(r, false));
             send_json(res, 200, {{"jobs", list}});
           }));
  http.Get(R"(/v1/jobs/(\d+))",
           wrap("/v1/jobs/{id}", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
             send_json(res, 200, job_manager().view(*job_manager().get(job_id(req)), true));
           }));
  http.Delete(R"(/v1/jobs/(\d+))",
              wrap("/v1/jobs/{id}", false, Access::Write, [this](const httplib::Request& req, httplib::Response& res) {
                const jobs::JobRecord r = job_manager().cancel(job_id(req));
                // 202: a running job is stopping (it checkpoints first); 200: it is cancelled already.
                send_json(res, r.state == jobs::JobState::Cancelled ? 200 : 202, job_manager().view(r, false));
              }));
  post(R"(/v1/jobs/(\d+)/resume)", "/v1/jobs/{id}/resume", false, Access::Write,
       [this](const httplib::Request& req, httplib::Response& res) {
         send_json(res, 200, job_manager().view(job_manager().resume(job_id(req)), false));
       });
  http.Get(R"(/v1/jobs/(\d+)/log)",
           wrap("/v1/jobs/{id}/log", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
             const fs::path log = fs::path(job_manager().job_dir(job_id(req))) / "job.log";
             std::string text = read_binary(log);
             const size_t limit = 256 * 1024;  // the tail: a long training log is mostly progress lines
             if (text.size() > limit) text = text.substr(text.size() - limit);
             res.set_content(text, "text/plain");
           }));
  http.Get(
      R"(/v1/jobs/(\d+)/artifacts)",
      wrap("/v1/jobs/{id}/artifacts", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
        const long id = job_id(req);
        const fs::path dir = job_manager().job_dir(id);
        json list = json::array();
        std::error_code ec;
        std::vector<std::pair<std::string, long>> files;
        for (auto it = fs::recursive_directory_iterator(dir, ec); it != fs::recursive_directory_iterator();
             it.increment(ec)) {
          const fs::path rel = fs::relative(it->path(), dir, ec);
          if (hidden_artifact(rel)) {
            it.disable_recursion_pending();
            continue;
          }
          // Files being written (NAME.tmp or write_file_atomic's NAME.tmp.PID.N) are not artifacts yet.
          const std::string leaf = rel.filename().string();
          if (it->is_regular_file(ec) && rel.extension() != ".tmp" && leaf.find(".tmp.") == std::string::npos)
            files.emplace_back(rel.string(), static_cast<long>(it->file_size(ec)));
        }
        std::sort(files.begin(), files.end());
        for (const auto& [name, bytes] : files) {
          list.push_back(
              {{"name", name}, {"bytes", bytes}, {"url", "/v1/jobs/" + std::to_string(id) + "/artifacts/" + name}});
        }
        send_json(res, 200, {{"job", id}, {"artifacts", list}});
      }));
  http.Get(R"(/v1/jobs/(\d+)/artifacts/(.+))",
           wrap("/v1/jobs/{id}/artifacts/{name}", false, Access::Read,
                [this](const httplib::Request& req, httplib::Response& res) {
                  const fs::path dir = fs::weakly_canonical(job_manager().job_dir(job_id(req)));
                  const std::string name = req.matches[2];
                  std::error_code ec;
                  const fs::path file = fs::weakly_canonical(dir / name, ec);
                  const fs::path rel = file.lexically_relative(dir);
                  if (ec || rel.empty() || *rel.begin() == "..")
                    throw ApiError(ErrorType::Forbidden, "artifact '" + name + "' is outside the job's directory");
                  if (!fs::is_regular_file(file, ec))
                    throw ApiError(ErrorType::NotFound, "job has no artifact '" + name + "'");
                  res.set_content(read_binary(file), content_type_of(file));
                }));
  http.Get("/v1/cluster",
           wrap("/v1/cluster", false, Access::Read, [this](const httplib::Request&, httplib::Response& res) {
             send_json(res, 200, job_manager().cluster());
           }));
  // Server-sent events: the job as JSON whenever it changes (event "job"), then event "end" once it stops.
  http.Get(
      R"(/v1/jobs/(\d+)/events)",
      wrap("/v1/jobs/{id}/events", false, Access::Read, [this](const httplib::Request& req, httplib::Response& res) {
        const long id = job_id(req);
        // A stream holds its connection for as long as the job runs: 300 of them once left /health no thread.
        if (event_streams.fetch_add(1) >= options.max_event_streams) {
          --event_streams;
          throw ApiError(ErrorType::Unavailable,
                         std::to_string(options.max_event_streams) +
                             " event streams are open, the server's limit (--max-event-streams); poll GET /v1/jobs/" +
                             std::to_string(id) + " or retry later",
                         5);
        }
        // Counted down when httplib lets the provider go (the stream ended or the client left).
        std::shared_ptr<void> slot(nullptr, [this](void*) { --event_streams; });
        auto last = std::make_shared<std::string>();
        auto idle = std::make_shared<int>(0);
        res.set_header("Cache-Control", "no-cache");
        res.set_chunked_content_provider("text/event-stream", [this, id, last, idle, slot](size_t,
                                                                                           httplib::DataSink& sink) {
          ConnectionGuard::streaming();  // as long as the job runs: no deadline
          const auto r = job_manager().get(id);
          if (!r) {
            sink.done();
            return true;
          }
          const std::string data = job_manager().view(*r, false).dump(-1, ' ', false, json::error_handler_t::replace);
          if (data != *last) {
            const std::string event = "event: job\ndata: " + data + "\n\n";
            if (!sink.write(event.data(), event.size())) return false;
            *last = data;
            *idle = 0;
          } else if (++*idle % 30 == 0) {
            const std::string ping = ": keep-alive\n\n";  // every ~15 s: proxies keep the stream open
            if (!sink.write(ping.data(), ping.size())) return false;
          }
          const bool over = jobs::is_terminal(r->state) || r->state == jobs::JobState::Interrupted;
          if (over) {
            const std::string end = "event: end\ndata: " + data + "\n\n";
            sink.write(end.data(), end.size());
            sink.done();
            return true;
          }
          std::this_thread::sleep_for(std::chrono::milliseconds(500));
          return sink.is_writable();
        });
      }));
}

}  // namespace voxeld::http
