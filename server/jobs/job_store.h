// The job records: one SQLite file in the state directory (WAL, synchronous=FULL), so a crash or kill -9 of the
// server loses no job that was already accepted. Requests are stored as the JSON text the server normalised.
#pragma once

#include <mutex>
#include <optional>
#include <string>
#include <vector>

struct sqlite3;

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
  long pid = 0;                                            // the child process while running
  int runs = 0;                                            // times started (a resume adds one)
  bool resume = false;                                     // the next start continues from the last checkpoint
};

class JobStore {
 public:
  explicit JobStore(const std::string& path);  // creates the file and schema if absent
  ~JobStore();
  JobStore(const JobStore&) = delete;
  JobStore& operator=(const JobStore&) = delete;

  // The new record's id is the next of every id this database has given out, and at least `min_id`: the caller
  // passes one past the job directories on disk, so a lost or truncated database never hands out an id again.
  long insert(const std::string& kind, const std::string& request, double now, long min_id = 1);
  void update(const JobRecord& record);  // every mutable field, by id
  void remove(long id);                  // a record whose job could not be set up (its directory not made)
  std::optional<JobRecord> get(long id) const;
  std::vector<JobRecord> list(std::optional<JobState> state = std::nullopt) const;  // newest first

 private:
  mutable std::mutex mutex_;
  sqlite3* db_ = nullptr;
  std::string path_;
};

}  // namespace voxeld::jobs
