// Runs jobs as child processes of the server (one voxeld command a step: simulate, train, detect, eval), so a crash
// or an out-of-memory kill in training cannot take the server down. Records live in the job store (SQLite, or a
// PostgreSQL server that several replicas share); artifacts, logs and the progress file in STATE_DIR/jobs/ID/ (a
// shared file system when replicas share the store). At most max_running jobs run at once on this server, each
// with job_threads compute threads at a lower CPU priority, so detection stays responsive. A replica claims a
// queued job under a lease it renews while the job runs.
// On SQLite (one server) a restart marks jobs that were running as interrupted, and resume() continues a train
// job from its last checkpoint. On a shared store a job whose replica stops (SIGTERM, kill -9, a lost database)
// goes back to the queue once its lease lapses, and any replica resumes it from its checkpoint.
#pragma once

#include <sys/types.h>

#include <condition_variable>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "jobs/job_spec.h"
#include "jobs/job_store.h"

namespace voxeld::jobs {

struct JobManagerOptions {
  std::string state_dir;       // jobs.sqlite and jobs/ID/
  std::string jobs_db;         // the store: sqlite:PATH or postgresql://...; empty: sqlite:STATE_DIR/jobs.sqlite
  std::string replica_id;      // this server in the store; empty: HOSTNAME:PID
  std::string address;         // where it listens, for /v1/cluster
  double lease_s = 30;         // a job's lease; renewed every third of it while the job runs
  int max_lapses = 3;          // a job whose replicas stopped this often while it ran fails instead of going back
  std::string binary;          // the voxeld executable that runs the steps
  int max_running = 1;         // jobs running at once; more wait queued
  int max_queued = 32;         // jobs waiting at most: one more is refused with 429 and Retry-After
  int job_threads = 1;         // compute threads of each job
  std::string device = "cpu";  // where train and detect steps run (the server's --device)
  int niceness = 10;           // CPU priority of job processes relative to the server
  double stop_grace_s = 30;    // after SIGTERM, SIGKILL a step that has not stopped
};

class JobManager {
 public:
  explicit JobManager(const JobManagerOptions& options);
  ~JobManager();  // shutdown()
  JobManager(const JobManager&) = delete;
  JobManager& operator=(const JobManager&) = delete;

  JobRecord submit(const nlohmann::json& normalised_request);
  // Throws ApiError 429 when the queue is full: checked before a request is verified (its checkpoints read), and
  // again by submit.
  void require_queue_room() const;
  std::optional<JobRecord> get(long id) const;
  std::vector<JobRecord> list(std::optional<JobState> state = std::nullopt) const;
  // Throws ApiError: 404 unknown id, 409 when the state forbids it.
  JobRecord cancel(long id);
  JobRecord resume(long id);

  std::string job_dir(long id) const;
  // The job as the API shows it; detailed adds the loss history, epochs and the eval report.
  nlohmann::json view(const JobRecord& record, bool detailed) const;
  std::map<std::string, long> count_by_state() const;
  // GET /v1/cluster: the store, this replica, every replica alive and the jobs running under a lease.
  nlohmann::json cluster() const;
  const std::string& replica_id() const { return options_.replica_id; }

  // Stops every running step (SIGTERM, then SIGKILL after the grace) and leaves those jobs interrupted.
  void shutdown();

 private:
  struct Running {
    pid_t pid = 0;
    std::vector<JobCommand> steps;
    size_t step = 0;
    bool cancel_requested = false;
    bool lost = false;        // another replica holds the job now: its outcome is not this server's to record
    double term_sent_at = 0;  // 0: no SIGTERM yet
  };
  void loop();
  void loop_once(double& retry_after);  // reaps ended steps, starts queued jobs; throws on a refused write
  void record_pending();                // writes the outcomes a full disk held back
  void keep_leases();                   // renews, stops what was lost or cancelled elsewhere, requeues the lapsed
  void stop_step(Running& run);         // SIGTERM to its process group, once
  void start_job(JobRecord record);
  bool launch_step(long id, Running& run);  // false: fork failed, the job is marked failed
  void reap(long id, Running& run, int status);
  // Appends a step's start to steps.json, or (update_last) adds its end to the last entry.
  void record_step(long id, const nlohmann::json& entry, bool update_last) const;
  void finish(long id, JobState state, const std::string& error);
  void requeue_stopped(long id, const std::string& why);  // shared store: a job this replica stops goes back
  void check_queue_room() const;  // with mutex_ held; throws ApiError 429 when max_queued wait already
  std::string log_tail(long id) const;

  JobManagerOptions options_;
  JobStore store_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::map<long, Running> running_;
  std::map<long, JobRecord> unrecorded_;  // ended jobs whose record a full disk has not taken yet
  double started_at_ = 0;
  double next_renewal_ = 0, renewed_at_ = 0;  // leases: when to renew next, when they last were
  bool stopping_ = false;
  std::thread thread_;
};

double unix_now();

}  // namespace voxeld::jobs
