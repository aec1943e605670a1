#include "jobs/job_store.h"

#include <sqlite3.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/statvfs.h>

#include <array>
#include <cerrno>

#include "common/error.h"

namespace voxeld::jobs {

namespace {

constexpr std::array<const char*, 6> kStateNames = {"queued", "running",   "succeeded",
                                                    "failed", "cancelled", "interrupted"};

// Whether the file system holding `path` is (nearly) full, or the process's file-size limit is (nearly) reached by
// the database or its write-ahead log.
bool storage_exhausted(const std::string& path) {
  constexpr unsigned long long kMargin = 1ull << 20;
  struct statvfs fs {};
  const std::string dir = path.substr(0, path.find_last_of('/') + 1);
  if (statvfs(dir.empty() ? "." : dir.c_str(), &fs) == 0 &&
      static_cast<unsigned long long>(fs.f_bavail) * fs.f_frsize < kMargin)
    return true;
  rlimit limit{};
  if (getrlimit(RLIMIT_FSIZE, &limit) != 0 || limit.rlim_cur == RLIM_INFINITY) return false;
  for (const std::string& file : {path, path + "-wal", path + "-shm"}) {
    struct stat st {};
    if (stat(file.c_str(), &st) == 0 && static_cast<unsigned long long>(st.st_size) + kMargin >= limit.rlim_cur)
      return true;
  }
  return false;
}

// A prepared statement that finalises itself.
class Statement {
 public:
  Statement(sqlite3* db, const char* sql, const std::string& path) : db_(db), path_(path) {
    if (sqlite3_prepare_v2(db, sql, -1, &stmt_, nullptr) != SQLITE_OK) fail("prepare");
  }
  ~Statement() { sqlite3_finalize(stmt_); }
  Statement& bind(int i, const std::string& v) {
    sqlite3_bind_text(stmt_, i, v.c_str(), static_cast<int>(v.size()), SQLITE_TRANSIENT);
    return *this;
  }
  Statement& bind(int i, double v) {
    sqlite3_bind_double(stmt_, i, v);
    return *this;
  }
  Statement& bind(int i, long v) {
    sqlite3_bind_int64(stmt_, i, v);
    return *this;
  }
  bool step() {
    const int rc = sqlite3_step(stmt_);
    if (rc == SQLITE_ROW) return true;
    if (rc != SQLITE_DONE) fail("step");
    return false;
  }
  std::string text(int i) const {
    const auto* p = sqlite3_column_text(stmt_, i);
    return p ? reinterpret_cast<const char*>(p) : "";
  }
  double real(int i) const { return sqlite3_column_double(stmt_, i); }
  long integer(int i) const { return static_cast<long>(sqlite3_column_int64(stmt_, i)); }

 private:
  [[noreturn]] void fail(const char* what) const {
    const std::string message = path_ + ": SQLite " + what + " failed: " + sqlite3_errmsg(db_);
    // A full disk, a quota or a file-size limit: SQLITE_FULL, or a refused write (SQLite keeps no errno for a
    // write past RLIMIT_FSIZE) while the disk or the limit is exhausted.
    const int code = sqlite3_extended_errcode(db_), e = sqlite3_system_errno(db_);
    if ((code & 0xff) == SQLITE_FULL || e == ENOSPC || e == EDQUOT || e == EFBIG ||
        (code == SQLITE_IOERR_WRITE && storage_exhausted(path_)))
      throw storage_full(message + " (no space left for the job database)");
    throw io_error(message);
  }
  sqlite3* db_;
  sqlite3_stmt* stmt_ = nullptr;
  std::string path_;
};

constexpr const char* kColumns =
    "id, kind, state, request, created_at, started_at, finished_at, error, pid, runs, resume";

JobRecord read_row(const Statement& s) {
  JobRecord r;
  r.id = s.integer(0);
  r.kind = s.text(1);
  r.state = parse_state(s.text(2)).value_or(JobState::Failed);
  r.request = s.text(3);
  r.created_at = s.real(4), r.started_at = s.real(5), r.finished_at = s.real(6);
  r.error = s.text(7);
  r.pid = s.integer(8);
  r.runs = static_cast<int>(s.integer(9));
  r.resume = s.integer(10) != 0;
  return r;
}

}  // namespace

const char* state_name(JobState state) {
  return kStateNames[static_cast<size_t>(state)];
}

std::optional<JobState> parse_state(const std::string& name) {
  for (size_t i = 0; i < kStateNames.size(); ++i) {
    if (name == kStateNames[i]) return static_cast<JobState>(i);
  }
  return std::nullopt;
}

bool is_terminal(JobState state) {
  return state == JobState::Succeeded || state == JobState::Failed || state == JobState::Cancelled;
}

JobStore::JobStore(const std::string& path) : path_(path) {
  if (sqlite3_open_v2(path.c_str(), &db_, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                      nullptr) != SQLITE_OK) {
    const std::string why = db_ ? sqlite3_errmsg(db_) : "out of memory";
    sqlite3_close(db_);
    throw io_error(path + ": cannot open the job database: " + why);
  }
  sqlite3_busy_timeout(db_, 5000);
  const char* schema =
      "PRAGMA journal_mode=WAL;"
      "PRAGMA synchronous=FULL;"
      "CREATE TABLE IF NOT EXISTS jobs ("
      "  id INTEGER PRIMARY KEY AUTOINCREMENT,"
      "  kind TEXT NOT NULL,"
      "  state TEXT NOT NULL,"
      "  request TEXT NOT NULL,"
      "  created_at REAL NOT NULL,"
      "  started_at REAL NOT NULL DEFAULT 0,"
      "  finished_at REAL NOT NULL DEFAULT 0,"
      "  error TEXT NOT NULL DEFAULT '',"
      "  pid INTEGER NOT NULL DEFAULT 0,"
      "  runs INTEGER NOT NULL DEFAULT 0,"
      "  resume INTEGER NOT NULL DEFAULT 0);";
  char* message = nullptr;
  if (sqlite3_exec(db_, schema, nullptr, nullptr, &message) != SQLITE_OK) {
    const std::string why = message ? message : "unknown";
    sqlite3_free(message);
    // A disk that takes no write (full, a quota, a file-size limit: SQLite says FULL or IOERR) is storage_full,
    // which the server survives without jobs; a damaged file stays an error at start.
    const int code = sqlite3_errcode(db_);
    sqlite3_close(db_);
    if (code == SQLITE_FULL || code == SQLITE_IOERR)
      throw storage_full(path + ": cannot create the job schema: " + why);
    throw io_error(path + ": cannot create the job schema: " + why);
  }
}

JobStore::~JobStore() {
  sqlite3_close(db_);
}

long JobStore::insert(const std::string& kind, const std::string& request, double now, long min_id) {
  std::lock_guard<std::mutex> lock(mutex_);
  // sqlite_sequence holds the largest id AUTOINCREMENT gave out (absent before the first insert).
  Statement s(db_,
              "INSERT INTO jobs (id, kind, state, request, created_at) VALUES (MAX(?, 1 + COALESCE((SELECT seq FROM "
              "sqlite_sequence WHERE name = 'jobs'), 0), 1 + COALESCE((SELECT MAX(id) FROM jobs), 0)), ?, 'queued', "
              "?, ?)",
              path_);
  s.bind(1, min_id).bind(2, kind).bind(3, request).bind(4, now);
  s.step();
  return static_cast<long>(sqlite3_last_insert_rowid(db_));
}

void JobStore::remove(long id) {
  std::lock_guard<std::mutex> lock(mutex_);
  Statement s(db_, "DELETE FROM jobs WHERE id = ?", path_);
  s.bind(1, id);
  s.step();
}

void JobStore::update(const JobRecord& r) {
  std::lock_guard<std::mutex> lock(mutex_);
  Statement s(db_,
              "UPDATE jobs SET state = ?, started_at = ?, finished_at = ?, error = ?, pid = ?, runs = ?, resume = ? "
              "WHERE id = ?",
              path_);
  s.bind(1, std::string(state_name(r.state)))
      .bind(2, r.started_at)
      .bind(3, r.finished_at)
      .bind(4, r.error)
      .bind(5, r.pid)
      .bind(6, static_cast<long>(r.runs))
      .bind(7, static_cast<long>(r.resume ? 1 : 0))
      .bind(8, r.id);
  s.step();
}

std::optional<JobRecord> JobStore::get(long id) const {
  std::lock_guard<std::mutex> lock(mutex_);
  Statement s(db_, (std::string("SELECT ") + kColumns + " FROM jobs WHERE id = ?").c_str(), path_);
  s.bind(1, id);
  if (!s.step()) return std::nullopt;
  return read_row(s);
}

std::vector<JobRecord> JobStore::list(std::optional<JobState> state) const {
  std::lock_guard<std::mutex> lock(mutex_);
  std::string sql = std::string("SELECT ") + kColumns + " FROM jobs";
  if (state) sql += " WHERE state = ?";
  sql += " ORDER BY id DESC";
  Statement s(db_, sql.c_str(), path_);
  if (state) s.bind(1, std::string(state_name(*state)));
  std::vector<JobRecord> out;
  while (s.step()) out.push_back(read_row(s));
  return out;
}

}  // namespace voxeld::jobs
