#include "jobs/job_manager.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>
#include <charconv>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "common/error.h"
#include "common/text.h"
#include "http/api_error.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace voxeld::jobs {

namespace {

using http::ApiError;
using http::ErrorType;

json read_json_file(const fs::path& path) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) return nullptr;
  try {
    return json::parse(text::read_file(path.string()));
  } catch (const std::exception&) {
    return nullptr;  // being replaced right now, or cut short by a kill: shown as absent
  }
}

// losses.csv (epoch,step,split,total,positive_cls,negative_cls,regression,direction,lr[,roi_confidence,
// roi_regression]) as a list of points.
json loss_history(const fs::path& csv) {
  json out = json::array();
  std::ifstream in(csv);
  std::string line;
  std::getline(in, line);  // header
  while (std::getline(in, line)) {
    std::vector<std::string> f;
    std::stringstream ss(line);
    std::string cell;
    while (std::getline(ss, cell, ',')) f.push_back(cell);
    if (f.size() < 8) continue;
    try {
      json p = {{"epoch", std::stoi(f[0])},      {"step", std::stol(f[1])},         {"split", f[2]},
                {"total", std::stod(f[3])},      {"positive_cls", std::stod(f[4])}, {"negative_cls", std::stod(f[5])},
                {"regression", std::stod(f[6])}, {"direction", std::stod(f[7])}};
      if (f.size() > 8 && !f[8].empty()) p["lr"] = std::stod(f[8]);
      if (f.size() > 10 && !f[9].empty()) p["roi_confidence"] = std::stod(f[9]), p["roi_regression"] = std::stod(f[10]);
      out.push_back(p);
    } catch (const std::exception&) {
      continue;  // a line being written
    }
  }
  return out;
}

std::string describe_exit(int status) {
  if (WIFEXITED(status)) return "exited with code " + std::to_string(WEXITSTATUS(status));
  if (WIFSIGNALED(status)) {
    const int sig = WTERMSIG(status);
    return std::string("was killed by signal ") + std::to_string(sig) + " (" + strsignal(sig) + ")" +
           (sig == SIGKILL ? ", perhaps out of memory" : "");
  }
  return "ended with status " + std::to_string(status);
}

}  // namespace

double unix_now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

namespace {
// A database that is missing or empty (0 bytes: truncated, or a disk that lost it) while job directories exist
// means job records were lost: said on stderr at start, since SQLite opens either as a new, empty database. The
// directories stay, and new ids are numbered past them (submit()).
void warn_of_lost_records(const fs::path& db, const fs::path& jobs_dir) {
  std::error_code ec;
  const bool exists = fs::exists(db, ec);
  const auto size = exists ? fs::file_size(db, ec) : 0;
  if (exists && (ec || size > 0)) return;
  long directories = 0;
  for (const auto& e : fs::directory_iterator(jobs_dir, ec)) directories += e.is_directory(ec) ? 1 : 0;
  if (!exists && directories == 0) return;  // a new state directory
  std::fprintf(stderr,
               "voxeld: warning: %s is %s: starting with no job records; %ld job directories in %s have no record "
               "now (kept; new jobs are numbered past them)\n",
               db.c_str(), exists ? "empty (0 bytes)" : "missing", directories, jobs_dir.c_str());
}

// Job steps run inside their job directory, so every path handed to them is absolute.
JobManagerOptions absolute_paths(JobManagerOptions o) {
  std::error_code ec;
  const fs::path state = fs::absolute(o.state_dir, ec);
  if (!ec) o.state_dir = state.lexically_normal().string();
  if (o.replica_id.empty()) {
    char host[256] = {};
    gethostname(host, sizeof(host) - 1);
    o.replica_id = std::string(host) + ":" + std::to_string(getpid());
  }
  return o;
}

// The store's URL: the embedded SQLite file of the state directory unless --jobs-db names another.
std::string store_url(const JobManagerOptions& o) {
  std::error_code ec;
  fs::create_directories(fs::path(o.state_dir) / "jobs", ec);
  if (ec) throw write_error(o.state_dir + ": cannot create the state directory", ec.value());
  if (!o.jobs_db.empty()) return o.jobs_db;
  const fs::path db = fs::path(o.state_dir) / "jobs.sqlite";
  warn_of_lost_records(db, fs::path(o.state_dir) / "jobs");
  return db.string();
}
}  // namespace

JobManager::JobManager(const JobManagerOptions& given)
    : options_(absolute_paths(given)), store_(store_url(options_)), started_at_(unix_now()) {
  // One server: whatever was running when the last one stopped (or was killed) can only be resumed now. A shared
  // store's running jobs belong to replicas that may be alive: a lapsed lease says when one is not.
  for (JobRecord r : store_.shared() ? std::vector<JobRecord>{} : store_.list(JobState::Running)) {
    r.state = JobState::Interrupted;
    r.error = "the server stopped while the job ran (pid " + std::to_string(r.pid) + "); resume it to continue";
    store_.update(r);  // the pid stays: resume() checks that this process has stopped
  }
  thread_ = std::thread([this] { loop(); });
}

JobManager::~JobManager() {
  shutdown();
}

std::string JobManager::job_dir(long id) const {
  return (fs::path(options_.state_dir) / "jobs" / std::to_string(id)).string();
}

JobRecord JobManager::submit(const json& request) {
  // A job directory no record owns (a database lost or truncated) is never adopted: the new id is past it.
  long past_dirs = 1;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(fs::path(options_.state_dir) / "jobs", ec)) {
    const std::string name = e.path().filename().string();
    long n = 0;
    const auto [end, err] = std::from_chars(name.data(), name.data() + name.size(), n);
    if (err == std::errc() && end == name.data() + name.size() && n >= past_dirs) past_dirs = n + 1;
  }
  // What the job will write against what the state disk has free: 8 x 20,000 SynthKITTI frames (about 300 GB)
  // were once accepted on a disk with 74 GB.
  const uint64_t needed = job_disk_estimate(request, (fs::path(options_.state_dir) / "datasets").string());
  const fs::space_info space = fs::space(options_.state_dir, ec);
  if (!ec && needed > space.available) {
    const auto gb = [](uint64_t b) {
      return std::to_string(b / (1ull << 30)) + "." + std::to_string(b % (1ull << 30) * 10 / (1ull << 30)) + " GiB";
    };
    throw ApiError(ErrorType::InsufficientStorage,
                   "the job would write about " + gb(needed) + ", the state disk has " + gb(space.available) + " free");
  }
  ec.clear();
  // Under the lock: the loop must not start the job before its directory exists (or its record is taken back).
  std::unique_lock<std::mutex> lock(mutex_);
  check_queue_room();
  const long id = store_.insert(request.at("kind").get<std::string>(), request.dump(), unix_now(), past_dirs);
  fs::create_directories(job_dir(id), ec);
  if (ec) {
    // Nothing half made stays behind: no record points at a directory that is not there.
    store_.remove(id);
    throw write_error(job_dir(id) + ": cannot create the job directory", ec.value());
  }
  lock.unlock();
  wake_.notify_all();
  return *store_.get(id);
}

std::optional<JobRecord> JobManager::get(long id) const {
  std::optional<JobRecord> r = store_.get(id);
  std::lock_guard<std::mutex> lock(mutex_);
  const auto pending = unrecorded_.find(id);
  if (r && pending != unrecorded_.end()) r = pending->second;  // its outcome, not yet in the database
  return r;
}

std::vector<JobRecord> JobManager::list(std::optional<JobState> state) const {
  std::vector<JobRecord> all = store_.list();
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<JobRecord> out;
  for (JobRecord& r : all) {
    const auto pending = unrecorded_.find(r.id);
    if (pending != unrecorded_.end()) r = pending->second;
    if (!state || r.state == *state) out.push_back(std::move(r));
  }
  return out;
}

JobRecord JobManager::cancel(long id) {
  std::lock_guard<std::mutex> lock(mutex_);
  std::optional<JobRecord> r = store_.get(id);
  if (!r) throw ApiError(ErrorType::NotFound, "no job " + std::to_string(id));
  if (is_terminal(r->state))
    throw ApiError(ErrorType::Conflict, "job " + std::to_string(id) + " is already " + state_name(r->state));
  auto it = running_.find(id);
  if (it == running_.end() && r->state == JobState::Running) {
    // Running on another replica: it stops the job at its next renewal (a few seconds) and records the end.
    store_.request_cancel(id);
    r->cancel_requested = true;
    return *r;
  }
  if (it == running_.end()) {
    // Queued or interrupted: nothing runs, so it ends now.
    r->state = JobState::Cancelled;
    r->finished_at = unix_now();
    r->error = "cancelled before it ran";
    store_.update(*r);
    return *r;
  }
  it->second.cancel_requested = true;
  stop_step(it->second);  // the step checkpoints and exits; loop() records it as cancelled
  return *r;
}

JobRecord JobManager::resume(long id) {
  std::lock_guard<std::mutex> lock(mutex_);
  std::optional<JobRecord> r = store_.get(id);
  if (!r) throw ApiError(ErrorType::NotFound, "no job " + std::to_string(id));
  if (r->state == JobState::Queued || r->state == JobState::Running || r->state == JobState::Succeeded) {
    throw ApiError(ErrorType::Conflict, "job " + std::to_string(id) + " is " + state_name(r->state) +
                                            "; only interrupted, failed or cancelled jobs resume");
  }
  // A step of the previous server may still be writing its last checkpoint (one machine: a shared store's steps
  // ran elsewhere, and their leases say when they stopped).
  if (!store_.shared() && r->pid > 0 && kill(static_cast<pid_t>(r->pid), 0) == 0) {
    std::ifstream cmdline("/proc/" + std::to_string(r->pid) + "/cmdline");
    std::string args((std::istreambuf_iterator<char>(cmdline)), std::istreambuf_iterator<char>());
    if (args.find(job_dir(id)) != std::string::npos)
      throw ApiError(ErrorType::Conflict, "job " + std::to_string(id) + "'s previous process " +
                                              std::to_string(r->pid) + " is still stopping; try again shortly");
  }
  check_queue_room();
  r->state = JobState::Queued;
  r->resume = r->kind == "train" && fs::exists(train_checkpoint(job_dir(id)));
  r->error.clear();
  r->finished_at = 0;
  store_.update(*r);
  wake_.notify_all();
  return *r;
}

void JobManager::require_queue_room() const {
  std::lock_guard<std::mutex> lock(mutex_);
  check_queue_room();
}

void JobManager::check_queue_room() const {
  const long queued = store_.count(JobState::Queued);  // of every replica sharing the store
  if (queued >= options_.max_queued) {
    // A job takes minutes: the client is told to come back in one (the queue moves no faster than that).
    throw ApiError(ErrorType::TooManyRequests,
                   std::to_string(queued) + " jobs are queued, the most this server takes (--max-queued-jobs " +
                       std::to_string(options_.max_queued) + "); try again when one has started",
                   60);
  }
}

namespace {
// What a record says of a run in progress (its process, lease and step), cleared once the run has ended.
void clear_run(JobRecord& r) {
  r.pid = 0, r.lease_until = 0, r.step_index = r.step_count = 0;
  r.step_name.clear();
}
}  // namespace

void JobManager::finish(long id, JobState state, const std::string& error) {
  std::optional<JobRecord> r = store_.get(id);
  if (!r) return;
  const bool mine = r->state == JobState::Running && r->replica == options_.replica_id;
  r->state = state;
  r->error = error;
  r->finished_at = unix_now();
  clear_run(*r);  // its process has ended
  try {
    if (!store_.update(*r, mine ? options_.replica_id : ""))
      std::fprintf(stderr, "voxeld: job %ld: another replica holds it now; this one's outcome is dropped\n", id);
  } catch (const Error& e) {
    // A full disk: the outcome is kept here and written once the database takes writes again (loop()).
    std::fprintf(stderr, "voxeld: job %ld ended but its record cannot be written yet: %s\n", id, e.what());
    unrecorded_[id] = *r;
  }
}

void JobManager::requeue_stopped(long id, const std::string& why) {
  std::optional<JobRecord> r = store_.get(id);
  if (!r) return;
  r->state = JobState::Queued;
  r->resume = r->kind == "train" && fs::exists(train_checkpoint(job_dir(id)));
  r->error = why;
  clear_run(*r);
  r->replica.clear();
  store_.update(*r, options_.replica_id);
}

void JobManager::stop_step(Running& run) {
  if (run.pid > 0 && run.term_sent_at == 0) {
    kill(-run.pid, SIGTERM);
    run.term_sent_at = unix_now();
  }
}

void JobManager::keep_leases() {
  const double now = unix_now();
  if (now < next_renewal_) return;
  next_renewal_ = now + options_.lease_s / 3;
  try {
    store_.heartbeat({options_.replica_id, options_.address, started_at_, now, options_.max_running});
    std::map<long, JobRecord> held;
    for (JobRecord& r : store_.renew(options_.replica_id, now + options_.lease_s)) held[r.id] = std::move(r);
    renewed_at_ = now;
    for (auto& [id, run] : running_) {
      const auto it = held.find(id);
      if (it == held.end() && !run.lost) {
        // Cancelled from another replica while queued again, or requeued after this one lost the store too long.
        std::fprintf(stderr, "voxeld: job %ld is no longer this replica's; stopping its step here\n", id);
        run.lost = true;
        stop_step(run);
      } else if (it != held.end() && it->second.cancel_requested && !run.cancel_requested) {
        run.cancel_requested = true;  // asked on another replica
        stop_step(run);
      }
    }
    // Held here but run by no step of this process: a replica restarted under the same --replica-id (a container
    // restarted in its pod) finds its previous life's jobs. They go back to the queue to resume.
    for (const auto& [id, r] : held) {
      if (!running_.count(id) && !unrecorded_.count(id))  // (an ended job whose outcome a full disk holds back)
        requeue_stopped(id, "replica " + options_.replica_id + " restarted while the job ran; queued again to resume");
    }
    if (store_.shared()) {
      for (long id : store_.requeue_lapsed(now, options_.max_lapses))
        std::fprintf(stderr, "voxeld: job %ld: the replica running it stopped renewing its lease\n", id);
    }
  } catch (const std::exception&) {
    // The shared store is out of reach: once the leases lapse another replica may take these jobs, so their steps
    // stop here first (each checkpoints), and whoever takes them resumes them.
    if (store_.shared() && now - renewed_at_ > options_.lease_s) {
      for (auto& [id, run] : running_) {
        run.lost = true;
        stop_step(run);
      }
    }
    throw;
  }
}

void JobManager::record_pending() {
  for (auto it = unrecorded_.begin(); it != unrecorded_.end();) {
    try {
      store_.update(it->second);
      it = unrecorded_.erase(it);
    } catch (const Error&) {
      return;  // still full: try again on the next pass
    }
  }
}

std::string JobManager::log_tail(long id) const {
  std::ifstream in(fs::path(job_dir(id)) / "job.log", std::ios::binary);
  std::string all((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  // Progress lines end in \r; the last complete line is the one that says what went wrong.
  for (char& c : all) {
    if (c == '\r') c = '\n';
  }
  std::vector<std::string> lines;
  std::stringstream ss(all);
  std::string line;
  while (std::getline(ss, line)) {
    if (line.find_first_not_of(" \t") != std::string::npos) lines.push_back(line);
  }
  std::string out;
  for (size_t i = lines.size() > 3 ? lines.size() - 3 : 0; i < lines.size(); ++i)
    out += (out.empty() ? "" : " | ") + lines[i];
  return out;
}

bool JobManager::launch_step(long id, Running& run) {
  const JobCommand& step = run.steps[run.step];
  const std::string dir = job_dir(id);
  std::error_code ec;
  fs::remove(fs::path(dir) / "progress.json", ec);  // each step writes its own
  const std::string log_path = (fs::path(dir) / "job.log").string();
  const int log_fd = open(log_path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (log_fd < 0) {
    finish(id, JobState::Failed, "cannot open " + log_path + ": " + std::strerror(errno));
    return false;
  }
  std::string header =
      "== step " + std::to_string(run.step + 1) + "/" + std::to_string(run.steps.size()) + " " + step.name + ": voxeld";
  for (const std::string& a : step.args) header += " " + a;
  header += "\n";
  if (write(log_fd, header.data(), header.size()) < 0) { /* the log is best effort */
  }

  // Everything the child needs is built before fork: between fork and exec only async-signal-safe calls.
  std::vector<std::string> args = {options_.binary};
  args.insert(args.end(), step.args.begin(), step.args.end());
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  const pid_t parent = getpid();
  const int niceness = options_.niceness;
  const pid_t pid = fork();
  if (pid == 0) {
    setpgid(0, 0);                     // its own group, so cancel reaches every thread and helper
    prctl(PR_SET_PDEATHSIG, SIGTERM);  // the server dies (even kill -9): the step checkpoints and stops
    if (getppid() != parent) _exit(126);
    sigset_t none;
    sigemptyset(&none);
    sigprocmask(SIG_SETMASK, &none, nullptr);  // serve blocks SIGTERM for its signal thread; the child must not
    signal(SIGPIPE, SIG_DFL);
    setpriority(PRIO_PROCESS, 0, niceness);
    const int null_fd = open("/dev/null", O_RDONLY);
    dup2(null_fd, 0);
    dup2(log_fd, 1);
    dup2(log_fd, 2);
    close_range(3, ~0U, 0);  // the listening socket and the database stay with the server
    if (chdir(dir.c_str()) != 0) _exit(126);
    execv(argv[0], argv.data());
    _exit(127);
  }
  close(log_fd);
  if (pid < 0) {
    finish(id, JobState::Failed, std::string("cannot start a process: ") + std::strerror(errno));
    return false;
  }
  run.pid = pid;
  std::optional<JobRecord> r = store_.get(id);
  if (r) {
    r->pid = pid;
    r->step_index = static_cast<int>(run.step + 1), r->step_count = static_cast<int>(run.steps.size());
    r->step_name = step.name;
    try {
      // For resume's check after a restart, and the step every replica shows; the step runs either way.
      store_.update(*r, options_.replica_id);
    } catch (const Error& e) {
      std::fprintf(stderr, "voxeld: job %ld: cannot record the pid of its step: %s\n", id, e.what());
    }
  }
  std::string command = "voxeld";
  for (const std::string& a : step.args)
    command += a.find_first_of(" \t'\"") == std::string::npos ? " " + a : " '" + a + "'";  // as a shell reads it
  record_step(id,
              {{"run", r ? r->runs : 0},
               {"index", run.step + 1},
               {"count", run.steps.size()},
               {"name", step.name},
               {"command", command},
               {"started_at", unix_now()},
               {"finished_at", nullptr},
               {"seconds", nullptr},
               {"outcome", nullptr}},
              false);
  return true;
}

void JobManager::record_step(long id, const json& entry, bool update_last) const {
  // steps.json: every step each run started, with its command, times and outcome (GET /v1/jobs/{id} "steps").
  const fs::path path = fs::path(job_dir(id)) / "steps.json";
  json steps = read_json_file(path);
  if (!steps.is_array()) steps = json::array();
  if (update_last && !steps.empty()) {
    json& last = steps.back();
    for (const auto& [key, value] : entry.items()) last[key] = value;
    if (last["started_at"].is_number() && last["finished_at"].is_number())
      last["seconds"] = last["finished_at"].get<double>() - last["started_at"].get<double>();
  } else {
    steps.push_back(entry);
  }
  try {
    text::write_file_atomic(path.string(), steps.dump(1) + "\n");
  } catch (const Error&) {
    // The record of steps is informative; the job itself goes on.
  }
}

// r: claimed, so running on this replica already.
void JobManager::start_job(JobRecord r) {
  const std::string dir = job_dir(r.id);
  std::error_code ec;
  fs::create_directories(dir, ec);
  json request = json::parse(r.request);
  bool resume = r.resume;
  // resume_from: the new job continues another job's run, so it starts from a copy of that run's files.
  if (request.contains("resume_from") && !fs::exists(train_checkpoint(dir))) {
    const fs::path from = fs::path(request["resume_from"]["checkpoint"].get<std::string>()).parent_path();
    fs::create_directories(fs::path(dir) / "train", ec);
    for (const char* name : {"latest.ckpt", "losses.csv", "epochs.json"}) {
      if (fs::exists(from / name))
        fs::copy_file(from / name, fs::path(dir) / "train" / name, fs::copy_options::overwrite_existing, ec);
    }
  }
  if (request.contains("resume_from")) resume = fs::exists(train_checkpoint(dir));
  Running run;
  try {
    run.steps = job_commands(request, dir, (fs::path(options_.state_dir) / "datasets").string(), resume,
                             options_.job_threads, options_.device);
  } catch (const Error& e) {
    if (e.kind() == Error::Kind::StorageFull) {
      // Back to the queue as it was: the loop tries again once there is room.
      r.state = JobState::Queued, r.runs -= 1, r.replica.clear();
      clear_run(r);
      store_.update(r, options_.replica_id);
      throw;
    }
    finish(r.id, JobState::Failed, std::string("cannot set the job up: ") + e.what());  // a tree since removed, ...
    return;
  }
  if (launch_step(r.id, run)) running_[r.id] = run;
}

void JobManager::reap(long id, Running& run, int status) {
  const bool ok = WIFEXITED(status) && WEXITSTATUS(status) == 0;
  const JobCommand& step = run.steps[run.step];
  // A job another replica runs now (or will): its record and its steps are that replica's to write.
  if (!run.lost)
    record_step(id, {{"finished_at", unix_now()}, {"outcome", ok ? "succeeded" : describe_exit(status)}}, true);
  if (run.lost) {
  } else if (run.cancel_requested) {
    finish(id, JobState::Cancelled, "cancelled during step '" + step.name + "'");
  } else if (stopping_ && store_.shared()) {
    requeue_stopped(id, "replica " + options_.replica_id + " stopped during step '" + step.name +
                            "'; queued again to resume on any replica");
  } else if (stopping_) {
    finish(id, JobState::Interrupted, "the server stopped during step '" + step.name + "'; resume it to continue");
  } else if (ok && run.step + 1 < run.steps.size()) {
    ++run.step;
    if (launch_step(id, run)) return;  // still running: the next step
  } else if (ok) {
    finish(id, JobState::Succeeded, "");
  } else if (WIFEXITED(status) && WEXITSTATUS(status) == 3) {
    finish(id, JobState::Interrupted, "step '" + step.name + "' was stopped from outside the server (SIGTERM)");
  } else {
    finish(id, JobState::Failed, "step '" + step.name + "' " + describe_exit(status) + ": " + log_tail(id));
  }
  run.pid = 0;
}

void JobManager::loop() {
  std::unique_lock<std::mutex> lock(mutex_);
  double retry_after = 0;  // after a failed write, queued jobs wait a little before the next try
  while (true) {
    try {
      loop_once(retry_after);
    } catch (const std::exception& e) {
      // Nothing thrown here may end the server (std::terminate): a full disk refuses a write, the loop goes on.
      std::fprintf(stderr, "voxeld: jobs: %s\n", e.what());
      retry_after = unix_now() + 5;
    }
    if (stopping_ && running_.empty()) return;
    wake_.wait_for(lock, std::chrono::milliseconds(200));
  }
}

void JobManager::loop_once(double& retry_after) {
  record_pending();
  for (auto it = running_.begin(); it != running_.end();) {
    int status = 0;
    const pid_t done = waitpid(it->second.pid, &status, WNOHANG);
    if (done == it->second.pid) {
      try {
        reap(it->first, it->second, status);
      } catch (const std::exception& e) {
        // The step has ended either way: the job fails with the reason instead of waiting on a reaped pid.
        finish(it->first, JobState::Failed,
               std::string("cannot go on after step '") + it->second.steps[it->second.step].name + "': " + e.what());
        it->second.pid = 0;
      }
      if (it->second.pid == 0) {
        it = running_.erase(it);
        continue;
      }
    } else if (it->second.term_sent_at > 0 && unix_now() - it->second.term_sent_at > options_.stop_grace_s) {
      kill(-it->second.pid, SIGKILL);
    }
    ++it;
  }
  keep_leases();
  // Only asked when a slot is free: the oldest queued job of the store, claimed by this replica.
  while (!stopping_ && static_cast<int>(running_.size()) < options_.max_running && unix_now() >= retry_after) {
    std::optional<JobRecord> next = store_.claim(options_.replica_id, unix_now(), unix_now() + options_.lease_s);
    if (!next) break;
    start_job(*next);
  }
}

void JobManager::shutdown() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (stopping_ && !thread_.joinable()) return;
    stopping_ = true;
    for (auto& [id, run] : running_) stop_step(run);
  }
  wake_.notify_all();
  if (thread_.joinable()) {
    thread_.join();
    try {
      store_.leave(options_.replica_id);
    } catch (const std::exception&) {
      // Its row ages out of /v1/cluster instead.
    }
  }
}

std::map<std::string, long> JobManager::count_by_state() const {
  std::map<std::string, long> counts;
  for (int s = 0; s <= static_cast<int>(JobState::Interrupted); ++s) counts[state_name(static_cast<JobState>(s))] = 0;
  for (const JobRecord& r : store_.list()) ++counts[state_name(r.state)];
  return counts;
}

json JobManager::cluster() const {
  const double now = unix_now();
  json running = json::object();
  json leases = json::array();
  for (const JobRecord& r : store_.list(JobState::Running)) {
    leases.push_back({{"job", r.id},
                      {"kind", r.kind},
                      {"replica", r.replica},
                      {"lease_until", r.lease_until},
                      {"step_name", r.step_name.empty() ? json(nullptr) : json(r.step_name)}});
    running[r.replica].push_back(r.id);
  }
  json replicas = json::array();
  for (const ReplicaRecord& p : store_.replicas(now - 3 * options_.lease_s)) {
    replicas.push_back({{"id", p.id},
                        {"address", p.address},
                        {"started_at", p.started_at},
                        {"heartbeat_at", p.heartbeat_at},
                        {"alive", p.heartbeat_at >= now - options_.lease_s},
                        {"max_running", p.max_running},
                        {"running", running.contains(p.id) ? running[p.id] : json::array()}});
  }
  return {{"store", store_.describe()},
          {"shared", store_.shared()},
          {"replica", options_.replica_id},
          {"lease_seconds", options_.lease_s},
          {"queued", store_.count(JobState::Queued)},
          {"replicas", replicas},
          {"leases", leases}};
}

json JobManager::view(const JobRecord& r, bool detailed) const {
  const fs::path dir = job_dir(r.id);
  json j = {{"id", r.id},
            {"kind", r.kind},
            {"state", state_name(r.state)},
            {"created_at", r.created_at},
            {"started_at", r.started_at > 0 ? json(r.started_at) : json(nullptr)},
            {"finished_at", r.finished_at > 0 ? json(r.finished_at) : json(nullptr)},
            {"error", r.error.empty() ? json(nullptr) : json(r.error)},
            {"runs", r.runs},
            {"replica", r.replica.empty() ? json(nullptr) : json(r.replica)},
            {"request", json::parse(r.request)}};
  json progress = read_json_file(dir / "progress.json");
  if (progress.is_null()) progress = json::object();
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = running_.find(r.id);
    if (it != running_.end()) {
      progress["step_index"] = it->second.step + 1;
      progress["step_count"] = it->second.steps.size();  // not "steps": a train step reports its own steps
      progress["step_name"] = it->second.steps[it->second.step].name;
    } else if (r.state == JobState::Running && r.step_count > 0) {  // running on another replica
      progress["step_index"] = r.step_index;
      progress["step_count"] = r.step_count;
      progress["step_name"] = r.step_name;
    }
  }
  if (r.state == JobState::Succeeded) progress["fraction"] = 1.0;
  j["progress"] = progress;
  // Read once: the summary always, the whole report when detailed.
  const json report =
      r.kind == "eval" || r.kind == "eval-tracking" ? read_json_file(dir / "report.json") : json(nullptr);
  if (r.kind == "eval-tracking" && report.is_object()) {
    // The headline figures of each class: the devkit's MOTA and ID switches, TrackEval's HOTA and IDF1.
    json summary = json::object();
    for (const auto& [protocol, keys] :
         {std::pair<const char*, std::vector<const char*>>{"kitti_devkit", {"MOTA", "MOTP", "IDS", "FRAG"}},
          {"trackeval", {"HOTA", "DetA", "AssA", "IDF1", "IDSW"}}}) {
      if (!report.contains(protocol)) continue;
      for (const auto& [cls, figures] : report[protocol]["classes"].items())
        for (const char* key : keys)
          if (figures.contains(key)) summary[cls][std::string(protocol) + "." + key] = figures[key];
    }
    j["tracking_summary"] = summary;
  }
  if (r.kind == "eval") {
    // The headline figures (moderate, strict IoU set) beside the full report, which `detailed` adds.
    if (report.is_object() && report.contains("strict")) {
      json summary = json::object();
      for (const auto& [cls, table] : report["strict"].items()) {
        for (const char* metric : {"3d", "bev", "bbox", "aos"}) {
          if (table.contains(metric) && table[metric].contains("moderate")) {
            summary[cls][metric] = {{"AP11", table[metric]["moderate"]["AP11"]},
                                    {"AP40", table[metric]["moderate"]["AP40"]}};
          }
        }
      }
      j["summary"] = {{"difficulty", "moderate"}, {"iou_set", "strict"}, {"classes", summary}};
      if (report.contains("per_frame_iou")) j["summary"]["mean_frame_iou"] = report["per_frame_iou"]["mean"];
    }
  }
  if (r.kind == "train") {
    const std::string ckpt = train_checkpoint(dir.string());
    j["checkpoint"] = fs::exists(ckpt) ? json(ckpt) : json(nullptr);
  }
  {
    const json steps = read_json_file(dir / "steps.json");
    j["steps"] = steps.is_array() ? steps : json::array();
  }
  if (detailed) {
    if (r.kind == "train") {
      j["loss_history"] = loss_history(dir / "train" / "losses.csv");
      json epochs = read_json_file(dir / "train" / "epochs.json");
      j["epochs"] = epochs.is_array() ? epochs : json::array();
    } else {
      j["report"] = report;
    }
  }
  return j;
}

}  // namespace voxeld::jobs
