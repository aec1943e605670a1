// The voxeld HTTP service: the route table, the readiness gate, authentication, limits, and the wrapper that turns
// everything a handler throws into the JSON error body with the right status.
#pragma once

#include <memory>
#include <string>
#include <vector>

namespace voxeld::http {

struct ServeOptions {
  std::string host = "127.0.0.1";
  int port = 8080;
  // Served at start, each NAME=PATH or PATH (named by its stem). None: every checkpoint of model_dir, or
  // model/zoo/cpu_real_roi_pair.ckpt without one.
  std::vector<std::string> models;
  std::string default_model;            // the name requests without ?model= get; empty: the first of `models`
  std::string model_dir;                // checkpoints listed by /v1/models and loadable by file name
  std::vector<std::string> data_roots;  // where {"path": ...} may point
  std::string api_key;                  // Bearer key for state-changing routes; empty: none needed
  bool auth_all = false;                // the key for every route but /health and /ready
  size_t max_body_bytes = 64u << 20;
  long max_points = 1'000'000;
  int http_threads = 4;       // HTTP threads kept ready; more start while connections are held (ConnectionGuard)
  int max_connections = 256;  // open connections at most: one more gets a 503 and is closed
  int max_event_streams = 32;
  int max_streams = 32;              // tracking streams (/v1/streams) held at once (503 above)
  double stream_idle_seconds = 300;  // a stream without a frame for this long is dropped
  size_t memory_budget_bytes = 0;    // bodies, decoded images and model loads together; 0: half the machine's memory
  int max_models = 8;  // served at once (a load of one more: 409)    // /v1/jobs/{id}/events open at once (503 above):
                       // the rest stay for everything else
  double header_timeout_s = 10;  // request line and headers within this; bodies and answers at 256 KiB/s after it
  size_t max_header_bytes = 64 * 1024;  // request line and headers at most (431 above; 100 headers at most too)
  int compute_threads = 2;
  std::string device = "cpu";  // where the served model runs: cpu, cuda, cuda:N
  int queue_capacity = 16;
  int max_batch = 1;         // queued detection requests taken into one forward pass
  std::string state_dir;     // jobs.sqlite and job directories; empty: default_state_dir()
  std::string binary;        // the voxeld executable that runs job steps (this one)
  int max_jobs = 1;          // jobs running at once
  int max_queued_jobs = 32;  // jobs waiting at most (429 with Retry-After above)
  int job_threads = 1;       // compute threads of a job (at lower CPU priority), beside the detection threads
  std::string jobs_db;       // the job store: sqlite:PATH or postgresql://...; empty: STATE_DIR/jobs.sqlite
  std::string replica_id;    // this server in a shared store; empty: HOSTNAME:PID
  double job_lease_s = 30;   // a running job's lease in the store (renewed every third of it)
};

class Server {
 public:
  explicit Server(const ServeOptions& options);
  ~Server();
  // Binds, loads the model in the background (the server answers 503 until it is ready), serves until stop().
  void run();
  void stop();
  int port() const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

std::string default_model_path();
std::string default_state_dir();  // $XDG_STATE_HOME/voxeld or ~/.local/state/voxeld

}  // namespace voxeld::http
