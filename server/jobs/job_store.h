// The job records. Requests are stored as the JSON text the server normalised.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "jobs/sql_database.h"

namespace voxeld::jobs {

enum class JobState { Queued, Running, Succeeded, Failed, Cancelled, Interrupted };
const char* state_name(JobState state);
std::optional<JobState> parse_state(const std::string& name);
bool is_terminal(JobState state);  // succeeded, failed, cancelled (interrupted can resume)

struct JobRecord {
  long id = 0;
  std::string kind;  // train | eval | eval-tracking
  JobState state = JobState::Queued;
  std::string request;                                     // normalised request JSON
  double created_at = 0, started_at = 0, finished_at = 0;  // Unix seconds; 0 = not yet
  std::string error;                                       // why it failed or was interrupted
  long pid = 0;                                            // the child process while running (on `replica`)
  int runs = 0;                                            // times started (a resume adds one)
  bool resume = false;                                     // the next start continues from the last checkpoint
  std::string replica;                                     // the server running it ('' when none)
  double lease_until = 0;                                  // the replica holds it until then unless it renews
  bool cancel_requested = false;                           // asked of another replica; its owner stops it
  int step_index = 0, step_count = 0;                      // the step running now (1-based), of how many
  std::string step_name;
  int lapses = 0;  // times a replica stopped holding it while it ran, and it went back to the queue
};

// A server sharing the store: it says it is alive at every lease renewal.
struct ReplicaRecord {
  std::string id;       // --replica-id (default HOST:PORT)
  std::string address;  // where it listens
  double started_at = 0, heartbeat_at = 0;
  int max_running = 0;  // its --max-running-jobs
};

// The job records on a SQL engine (jobs/sql_database.h): an embedded SQLite file (WAL, synchronous=FULL), so a
// crash or kill -9 of the server loses no job that was already accepted, or a PostgreSQL server the replicas of a
// cluster share. The schema is created, or an older one migrated, when the store opens.
class JobStore {
 public:
  // url: "sqlite:PATH", a bare PATH (SQLite), or "postgresql://..." / "postgres://..." (libpq's URI).
  explicit JobStore(const std::string& url);
  ~JobStore();
  JobStore(const JobStore&) = delete;
  JobStore& operator=(const JobStore&) = delete;

  bool shared() const;  // PostgreSQL: other replicas may hold its jobs
  std::string describe() const;

  // The new record's id is the next of every id this database has given out, and at least `min_id`: the caller
  // passes one past the job directories on disk, so a lost or truncated database never hands out an id again.
  long insert(const std::string& kind, const std::string& request, double now, long min_id = 1);
  // Every mutable field, by id. With held_by, only while that replica still runs the job: false when it does not.
  bool update(const JobRecord& record, const std::string& held_by = "");
  void remove(long id);  // a record whose job could not be set up (its directory not made)
  std::optional<JobRecord> get(long id) const;
  std::vector<JobRecord> list(std::optional<JobState> state = std::nullopt) const;  // newest first
  long count(JobState state) const;

  // The oldest queued job, now running on `replica` under a lease until lease_until (runs + 1); none when the queue
  // is empty. Two replicas never claim the same job (PostgreSQL: FOR UPDATE SKIP LOCKED; SQLite: one writer).
  std::optional<JobRecord> claim(const std::string& replica, double now, double lease_until);
  // Renews the lease of every job `replica` runs; returns those jobs (one it lost is not among them).
  std::vector<JobRecord> renew(const std::string& replica, double lease_until);
  // Jobs whose lease lapsed before `now` (their replica died or lost the database): queued again to resume from
  // their checkpoint, or failed once they lapsed max_lapses times. Returns the ids queued again and failed.
  std::vector<long> requeue_lapsed(double now, int max_lapses);
  // Asks the replica running the job to stop it (it sees the flag at its next renewal).
  void request_cancel(long id);

  void heartbeat(const ReplicaRecord& replica);
  void leave(const std::string& replica_id);
  // Replicas that renewed since `since` (older rows are dropped).
  std::vector<ReplicaRecord> replicas(double since) const;

 private:
  void migrate();
  std::unique_ptr<SqlDatabase> db_;
};

}  // namespace voxeld::jobs
