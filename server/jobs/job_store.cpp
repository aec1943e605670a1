#include "jobs/job_store.h"

#include <array>
#include <set>

#include "common/error.h"

namespace voxeld::jobs {

namespace {

constexpr std::array<const char*, 6> kStateNames = {"queued", "running",   "succeeded",
                                                    "failed", "cancelled", "interrupted"};

constexpr const char* kColumns =
    "id, kind, state, request, created_at, started_at, finished_at, error, pid, runs, resume, replica, lease_until, "
    "cancel_requested, step_index, step_count, step_name, lapses";

JobRecord read_row(const SqlRow& s) {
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
  r.replica = s.text(11);
  r.lease_until = s.real(12);
  r.cancel_requested = s.integer(13) != 0;
  r.step_index = static_cast<int>(s.integer(14)), r.step_count = static_cast<int>(s.integer(15));
  r.step_name = s.text(16);
  r.lapses = static_cast<int>(s.integer(17));
  return r;
}

std::vector<JobRecord> read_rows(const std::vector<SqlRow>& rows) {
  std::vector<JobRecord> out;
  for (const SqlRow& row : rows) out.push_back(read_row(row));
  return out;
}

// The columns a job has beyond the first schema's eleven (a store written by an older voxeld gets them added).
struct Column {
  const char* name;
  const char* sqlite_type;
  const char* postgres_type;
};
constexpr std::array<Column, 7> kAddedColumns = {{
    {"replica", "TEXT NOT NULL DEFAULT ''", "TEXT NOT NULL DEFAULT ''"},
    {"lease_until", "REAL NOT NULL DEFAULT 0", "DOUBLE PRECISION NOT NULL DEFAULT 0"},
    {"cancel_requested", "INTEGER NOT NULL DEFAULT 0", "INTEGER NOT NULL DEFAULT 0"},
    {"step_index", "INTEGER NOT NULL DEFAULT 0", "INTEGER NOT NULL DEFAULT 0"},
    {"step_count", "INTEGER NOT NULL DEFAULT 0", "INTEGER NOT NULL DEFAULT 0"},
    {"step_name", "TEXT NOT NULL DEFAULT ''", "TEXT NOT NULL DEFAULT ''"},
    {"lapses", "INTEGER NOT NULL DEFAULT 0", "INTEGER NOT NULL DEFAULT 0"},
}};

constexpr const char* kSqliteSchema =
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
    "  resume INTEGER NOT NULL DEFAULT 0);"
    "CREATE TABLE IF NOT EXISTS voxeld_counters (name TEXT PRIMARY KEY, value INTEGER NOT NULL);"
    "CREATE TABLE IF NOT EXISTS replicas (id TEXT PRIMARY KEY, address TEXT NOT NULL, started_at REAL NOT NULL,"
    "  heartbeat_at REAL NOT NULL, max_running INTEGER NOT NULL);";

constexpr const char* kPostgresSchema =
    "CREATE TABLE IF NOT EXISTS jobs ("
    "  id BIGINT PRIMARY KEY,"
    "  kind TEXT NOT NULL,"
    "  state TEXT NOT NULL,"
    "  request TEXT NOT NULL,"
    "  created_at DOUBLE PRECISION NOT NULL,"
    "  started_at DOUBLE PRECISION NOT NULL DEFAULT 0,"
    "  finished_at DOUBLE PRECISION NOT NULL DEFAULT 0,"
    "  error TEXT NOT NULL DEFAULT '',"
    "  pid BIGINT NOT NULL DEFAULT 0,"
    "  runs INTEGER NOT NULL DEFAULT 0,"
    "  resume INTEGER NOT NULL DEFAULT 0);"
    "CREATE INDEX IF NOT EXISTS jobs_state ON jobs (state, id);"
    "CREATE TABLE IF NOT EXISTS voxeld_counters (name TEXT PRIMARY KEY, value BIGINT NOT NULL);"
    "CREATE TABLE IF NOT EXISTS replicas (id TEXT PRIMARY KEY, address TEXT NOT NULL,"
    "  started_at DOUBLE PRECISION NOT NULL, heartbeat_at DOUBLE PRECISION NOT NULL, max_running INTEGER NOT NULL);";

// The replicas' schema work is serialised by this advisory lock (two replicas starting at once).
constexpr long kSchemaLock = 0x766f78656c64;  // "voxeld"

bool is_postgres_url(const std::string& url) {
  return url.rfind("postgresql://", 0) == 0 || url.rfind("postgres://", 0) == 0;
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

JobStore::JobStore(const std::string& url) {
  if (is_postgres_url(url)) {
    try {
      db_ = open_postgres(url);
    } catch (const DatabaseUnavailable& e) {
      throw io_error(e.what());  // at start: the server does not come up without its store
    }
  } else {
    db_ = open_sqlite(url.rfind("sqlite:", 0) == 0 ? url.substr(7) : url);
  }
  migrate();
}

JobStore::~JobStore() = default;

bool JobStore::shared() const {
  return db_->engine() == SqlDatabase::Engine::Postgres;
}

std::string JobStore::describe() const {
  return db_->describe();
}

void JobStore::migrate() {
  const bool pg = shared();
  if (pg) db_->query("SELECT pg_advisory_lock($1)", {kSchemaLock});
  try {
    db_->script(pg ? kPostgresSchema : kSqliteSchema);
    std::set<std::string> have;
    for (const SqlRow& row :
         db_->query(pg ? "SELECT column_name FROM information_schema.columns WHERE table_name = 'jobs' AND "
                         "table_schema = current_schema()"
                       : "SELECT name FROM pragma_table_info('jobs')"))
      have.insert(row.text(0));
    for (const Column& c : kAddedColumns) {
      if (!have.count(c.name))
        db_->script(std::string("ALTER TABLE jobs ADD COLUMN ") + c.name + " " +
                    (pg ? c.postgres_type : c.sqlite_type));
    }
    // The id counter: past every id in the table and (SQLite) every id AUTOINCREMENT gave out before it existed.
    db_->query(pg ? "INSERT INTO voxeld_counters (name, value) SELECT 'job_id', COALESCE(MAX(id), 0) FROM jobs "
                    "ON CONFLICT (name) DO NOTHING"
                  : "INSERT INTO voxeld_counters (name, value) SELECT 'job_id', MAX(COALESCE((SELECT MAX(id) FROM "
                    "jobs), 0), COALESCE((SELECT seq FROM sqlite_sequence WHERE name = 'jobs'), 0)) "
                    "WHERE true ON CONFLICT (name) DO NOTHING");
  } catch (...) {
    if (pg) db_->query("SELECT pg_advisory_unlock($1)", {kSchemaLock});
    throw;
  }
  if (pg) db_->query("SELECT pg_advisory_unlock($1)", {kSchemaLock});
}

long JobStore::insert(const std::string& kind, const std::string& request, double now, long min_id) {
  long id = 0;
  const char* greatest = shared() ? "GREATEST" : "MAX";
  db_->transaction([&] {
    // The counter's row lock orders concurrent inserts (of every replica): each takes the next id.
    const auto rows = db_->query(std::string("UPDATE voxeld_counters SET value = ") + greatest +
                                     "(value + 1, $1) WHERE name = 'job_id' RETURNING value",
                                 {min_id});
    if (rows.empty()) throw io_error(describe() + ": the job id counter is missing");
    id = rows[0].integer(0);
    db_->query("INSERT INTO jobs (id, kind, state, request, created_at) VALUES ($1, $2, 'queued', $3, $4)",
               {id, kind, request, now});
  });
  return id;
}

void JobStore::remove(long id) {
  db_->query("DELETE FROM jobs WHERE id = $1", {id});
}

bool JobStore::update(const JobRecord& r, const std::string& held_by) {
  std::string sql =
      "UPDATE jobs SET state = $1, started_at = $2, finished_at = $3, error = $4, pid = $5, runs = $6, resume = $7, "
      "replica = $8, lease_until = $9, cancel_requested = $10, step_index = $11, step_count = $12, step_name = $13, "
      "lapses = $14 WHERE id = $15";
  if (!held_by.empty()) sql += " AND replica = $16 AND state = 'running'";
  sql += " RETURNING id";
  std::vector<SqlValue> params = {std::string(state_name(r.state)),
                                  r.started_at,
                                  r.finished_at,
                                  r.error,
                                  r.pid,
                                  static_cast<long>(r.runs),
                                  static_cast<long>(r.resume ? 1 : 0),
                                  r.replica,
                                  r.lease_until,
                                  static_cast<long>(r.cancel_requested ? 1 : 0),
                                  static_cast<long>(r.step_index),
                                  static_cast<long>(r.step_count),
                                  r.step_name,
                                  static_cast<long>(r.lapses),
                                  r.id};
  if (!held_by.empty()) params.push_back(held_by);  // PostgreSQL refuses a parameter the statement does not use
  return !db_->query(sql, params).empty();
}

std::optional<JobRecord> JobStore::get(long id) const {
  const auto rows = db_->query(std::string("SELECT ") + kColumns + " FROM jobs WHERE id = $1", {id});
  if (rows.empty()) return std::nullopt;
  return read_row(rows[0]);
}

std::vector<JobRecord> JobStore::list(std::optional<JobState> state) const {
  std::string sql = std::string("SELECT ") + kColumns + " FROM jobs";
  if (state) sql += " WHERE state = $1";
  sql += " ORDER BY id DESC";
  return read_rows(
      db_->query(sql, state ? std::vector<SqlValue>{std::string(state_name(*state))} : std::vector<SqlValue>{}));
}

long JobStore::count(JobState state) const {
  return db_->query("SELECT COUNT(*) FROM jobs WHERE state = $1", {std::string(state_name(state))}).at(0).integer(0);
}

std::optional<JobRecord> JobStore::claim(const std::string& replica, double now, double lease_until) {
  // SKIP LOCKED: a row another replica is claiming this instant is passed over, not waited on.
  const std::string pick = std::string("SELECT id FROM jobs WHERE state = 'queued' ORDER BY id LIMIT 1") +
                           (shared() ? " FOR UPDATE SKIP LOCKED" : "");
  std::vector<SqlRow> rows;
  db_->transaction([&] {
    rows = db_->query(
        "UPDATE jobs SET state = 'running', replica = $1, lease_until = $2, started_at = $3, "
        "finished_at = 0, runs = runs + 1, error = '', pid = 0, cancel_requested = 0, step_index = 0, "
        "step_count = 0, step_name = '' WHERE id = (" +
            pick + ") RETURNING " + kColumns,
        {replica, lease_until, now});
  });
  if (rows.empty()) return std::nullopt;
  return read_row(rows[0]);
}

std::vector<JobRecord> JobStore::renew(const std::string& replica, double lease_until) {
  return read_rows(db_->query(std::string("UPDATE jobs SET lease_until = $2 WHERE state = 'running' AND replica = $1 "
                                          "RETURNING ") +
                                  kColumns,
                              {replica, lease_until}));
}

std::vector<long> JobStore::requeue_lapsed(double now, int max_lapses) {
  std::vector<long> ids;
  db_->transaction([&] {
    for (const SqlRow& row : db_->query(
             "UPDATE jobs SET state = 'queued', resume = CASE WHEN kind = 'train' THEN 1 ELSE 0 END, lapses = lapses "
             "+ 1, error = 'replica ' || replica || ' stopped renewing its lease while the job ran; queued again to "
             "resume', replica = '', pid = 0, lease_until = 0, step_index = 0, step_count = 0, step_name = '' "
             "WHERE state = 'running' AND lease_until > 0 AND lease_until < $1 AND lapses < $2 RETURNING id",
             {now, static_cast<long>(max_lapses)}))
      ids.push_back(row.integer(0));
    for (const SqlRow& row :
         db_->query("UPDATE jobs SET state = 'failed', finished_at = $1, error = 'the replicas running it stopped ' || "
                    "CAST(lapses + 1 AS TEXT) || ' times while it ran; not queued again', replica = '', pid = 0, "
                    "lease_until = 0 WHERE state = 'running' AND lease_until > 0 AND lease_until < $1 AND lapses >= $2 "
                    "RETURNING id",
                    {now, static_cast<long>(max_lapses)}))
      ids.push_back(row.integer(0));
  });
  return ids;
}

void JobStore::request_cancel(long id) {
  db_->query("UPDATE jobs SET cancel_requested = 1 WHERE id = $1 AND state = 'running'", {id});
}

void JobStore::heartbeat(const ReplicaRecord& r) {
  db_->query(
      "INSERT INTO replicas (id, address, started_at, heartbeat_at, max_running) VALUES ($1, $2, $3, $4, $5) "
      "ON CONFLICT (id) DO UPDATE SET address = excluded.address, started_at = excluded.started_at, "
      "heartbeat_at = excluded.heartbeat_at, max_running = excluded.max_running",
      {r.id, r.address, r.started_at, r.heartbeat_at, static_cast<long>(r.max_running)});
}

void JobStore::leave(const std::string& replica_id) {
  db_->query("DELETE FROM replicas WHERE id = $1", {replica_id});
}

std::vector<ReplicaRecord> JobStore::replicas(double since) const {
  db_->query("DELETE FROM replicas WHERE heartbeat_at < $1", {since});
  std::vector<ReplicaRecord> out;
  for (const SqlRow& row :
       db_->query("SELECT id, address, started_at, heartbeat_at, max_running FROM replicas ORDER BY id")) {
    ReplicaRecord r;
    r.id = row.text(0), r.address = row.text(1);
    r.started_at = row.real(2), r.heartbeat_at = row.real(3);
    r.max_running = static_cast<int>(row.integer(4));
    out.push_back(r);
  }
  return out;
}

}  // namespace voxeld::jobs
