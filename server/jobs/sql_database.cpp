#include "jobs/sql_database.h"

#include <libpq-fe.h>
#include <sqlite3.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/statvfs.h>

#include <cerrno>
#include <charconv>
#include <chrono>
#include <mutex>
#include <thread>

#include "common/error.h"

namespace voxeld::jobs {

long SqlRow::integer(size_t i) const {
  const std::string s = text(i);
  long v = 0;
  std::from_chars(s.data(), s.data() + s.size(), v);
  return v;
}

double SqlRow::real(size_t i) const {
  const std::string s = text(i);
  return s.empty() ? 0 : std::strtod(s.c_str(), nullptr);
}

std::string redact_url(const std::string& url) {
  // scheme://user:password@host... -> scheme://user:***@host...
  const size_t scheme = url.find("://");
  const size_t at = url.find('@', scheme == std::string::npos ? 0 : scheme + 3);
  if (scheme == std::string::npos || at == std::string::npos) return url;
  const size_t colon = url.find(':', scheme + 3);
  if (colon == std::string::npos || colon > at) return url;
  return url.substr(0, colon + 1) + "***" + url.substr(at);
}

namespace {

// ---------------------------------------------------------------------------------------------------- SQLite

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

[[noreturn]] void sqlite_fail(sqlite3* db, const std::string& path, const char* what) {
  const std::string message = path + ": SQLite " + what + " failed: " + sqlite3_errmsg(db);
  // A full disk, a quota or a file-size limit: SQLITE_FULL, or a refused write (SQLite keeps no errno for a write
  // past RLIMIT_FSIZE) while the disk or the limit is exhausted.
  const int code = sqlite3_extended_errcode(db), e = sqlite3_system_errno(db);
  if ((code & 0xff) == SQLITE_FULL || e == ENOSPC || e == EDQUOT || e == EFBIG ||
      ((code & 0xff) == SQLITE_IOERR && storage_exhausted(path)))
    throw storage_full(message + " (no space left for the job database)");
  throw io_error(message);
}

class SqliteDatabase final : public SqlDatabase {
 public:
  explicit SqliteDatabase(const std::string& path) : path_(path) {
    if (sqlite3_open_v2(path.c_str(), &db_, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                        nullptr) != SQLITE_OK) {
      const std::string why = db_ ? sqlite3_errmsg(db_) : "out of memory";
      sqlite3_close(db_);
      throw io_error(path + ": cannot open the job database: " + why);
    }
    sqlite3_busy_timeout(db_, 5000);
  }
  ~SqliteDatabase() override { sqlite3_close(db_); }
  Engine engine() const override { return Engine::Sqlite; }
  std::string describe() const override { return "sqlite:" + path_; }

  std::vector<SqlRow> query(const std::string& sql, const std::vector<SqlValue>& params) override {
    std::lock_guard<std::recursive_mutex> lock(mutex_);
    sqlite3_stmt* stmt = nullptr;
    if (sqlite3_prepare_v2(db_, sql.c_str(), -1, &stmt, nullptr) != SQLITE_OK) sqlite_fail(db_, path_, "prepare");
    std::unique_ptr<sqlite3_stmt, int (*)(sqlite3_stmt*)> owned(stmt, sqlite3_finalize);
    for (size_t i = 0; i < params.size(); ++i) {
      const int at = sqlite3_bind_parameter_index(stmt, ("$" + std::to_string(i + 1)).c_str());
      if (at == 0) continue;  // a parameter this statement does not use
      const SqlValue& v = params[i];
      if (const auto* s = std::get_if<std::string>(&v))
        sqlite3_bind_text(stmt, at, s->c_str(), static_cast<int>(s->size()), SQLITE_TRANSIENT);
      else if (const auto* n = std::get_if<long>(&v))
        sqlite3_bind_int64(stmt, at, *n);
      else if (const auto* d = std::get_if<double>(&v))
        sqlite3_bind_double(stmt, at, *d);
      else
        sqlite3_bind_null(stmt, at);
    }
    std::vector<SqlRow> rows;
    while (true) {
      const int rc = sqlite3_step(stmt);
      if (rc == SQLITE_DONE) break;
      if (rc != SQLITE_ROW) sqlite_fail(db_, path_, "step");
      SqlRow row;
      for (int c = 0; c < sqlite3_column_count(stmt); ++c) {
        const auto* p = sqlite3_column_text(stmt, c);
        row.cells.push_back(p ? std::optional<std::string>(reinterpret_cast<const char*>(p)) : std::nullopt);
      }
      rows.push_back(std::move(row));
    }
    return rows;
  }

  void script(const std::string& sql) override {
    std::lock_guard<std::recursive_mutex> lock(mutex_);
    char* message = nullptr;
    if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &message) != SQLITE_OK) {
      const std::string why = message ? message : "unknown";
      sqlite3_free(message);
      // A disk that takes no write (full, a quota, a file-size limit: SQLite says FULL or IOERR) is storage_full,
      // which the server survives without jobs; a damaged file stays an error at start.
      const int code = sqlite3_errcode(db_);
      if (code == SQLITE_FULL || code == SQLITE_IOERR)
        throw storage_full(path_ + ": cannot create the job schema: " + why);
      throw io_error(path_ + ": cannot create the job schema: " + why);
    }
  }

  void transaction(const std::function<void()>& body) override {
    std::lock_guard<std::recursive_mutex> lock(mutex_);  // one connection: its transaction is this thread's
    query("BEGIN IMMEDIATE", {});
    try {
      body();
    } catch (...) {
      sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
      throw;
    }
    query("COMMIT", {});
  }

 private:
  std::recursive_mutex mutex_;
  sqlite3* db_ = nullptr;
  std::string path_;
};

// ------------------------------------------------------------------------------------------------ PostgreSQL

class PostgresDatabase final : public SqlDatabase {
 public:
  explicit PostgresDatabase(const std::string& url) : url_(url) {
    std::lock_guard<std::recursive_mutex> lock(mutex_);
    connect();
  }
  ~PostgresDatabase() override {
    if (conn_) PQfinish(conn_);
  }
  Engine engine() const override { return Engine::Postgres; }
  std::string describe() const override { return redact_url(url_); }

  std::vector<SqlRow> query(const std::string& sql, const std::vector<SqlValue>& params) override {
    std::lock_guard<std::recursive_mutex> lock(mutex_);
    // A connection the server dropped (a restart, a failover) is made again once, outside a transaction: inside
    // one, the transaction is lost with it and the caller's body must fail.
    for (int attempt = 0;; ++attempt) {
      if (!conn_ || PQstatus(conn_) != CONNECTION_OK) {
        if (in_transaction_) throw DatabaseUnavailable(describe() + ": the connection was lost in a transaction");
        connect();
      }
      std::vector<std::string> text(params.size());
      std::vector<const char*> values(params.size());
      for (size_t i = 0; i < params.size(); ++i) {
        const SqlValue& v = params[i];
        if (const auto* s = std::get_if<std::string>(&v))
          text[i] = *s;
        else if (const auto* n = std::get_if<long>(&v))
          text[i] = std::to_string(*n);
        else if (const auto* d = std::get_if<double>(&v)) {
          char cell[32];
          std::snprintf(cell, sizeof(cell), "%.17g", *d);
          text[i] = cell;
        }
        values[i] = std::holds_alternative<std::nullptr_t>(v) ? nullptr : text[i].c_str();
      }
      PGresult* res = PQexecParams(conn_, sql.c_str(), static_cast<int>(params.size()), nullptr, values.data(), nullptr,
                                   nullptr, 0);
      std::unique_ptr<PGresult, void (*)(PGresult*)> owned(res, PQclear);
      const ExecStatusType status = res ? PQresultStatus(res) : PGRES_FATAL_ERROR;
      if (status == PGRES_COMMAND_OK || status == PGRES_TUPLES_OK) {
        std::vector<SqlRow> rows(static_cast<size_t>(PQntuples(res)));
        for (int r = 0; r < PQntuples(res); ++r)
          for (int c = 0; c < PQnfields(res); ++c)
            rows[static_cast<size_t>(r)].cells.push_back(
                PQgetisnull(res, r, c) ? std::nullopt : std::optional<std::string>(PQgetvalue(res, r, c)));
        return rows;
      }
      if (PQstatus(conn_) != CONNECTION_OK && attempt == 0 && !in_transaction_) continue;
      fail(res, sql);
    }
  }

  void script(const std::string& sql) override {
    std::lock_guard<std::recursive_mutex> lock(mutex_);
    if (!conn_ || PQstatus(conn_) != CONNECTION_OK) connect();
    PGresult* res = PQexec(conn_, sql.c_str());
    std::unique_ptr<PGresult, void (*)(PGresult*)> owned(res, PQclear);
    const ExecStatusType status = res ? PQresultStatus(res) : PGRES_FATAL_ERROR;
    if (status != PGRES_COMMAND_OK && status != PGRES_TUPLES_OK) fail(res, "the job schema");
  }

  void transaction(const std::function<void()>& body) override {
    std::lock_guard<std::recursive_mutex> lock(mutex_);
    query("BEGIN", {});
    in_transaction_ = true;
    try {
      body();
      query("COMMIT", {});
      in_transaction_ = false;
    } catch (...) {
      in_transaction_ = false;
      if (conn_ && PQstatus(conn_) == CONNECTION_OK) PQclear(PQexec(conn_, "ROLLBACK"));
      throw;
    }
  }

 private:
  void connect() {
    if (conn_) PQfinish(conn_);
    // Defaults the URL may override (its settings come last): a server that does not answer is given up on in
    // 10 s, and a connection that went dead (a failover, a cut link) is noticed by TCP keepalives within about 25 s,
    // not after the kernel's two hours, while the store's lock is held.
    const char* keys[] = {"connect_timeout",  "keepalives",       "keepalives_idle", "keepalives_interval",
                          "keepalives_count", "application_name", "dbname",          nullptr};
    const char* values[] = {"10", "1", "10", "5", "3", "voxeld", url_.c_str(), nullptr};
    conn_ = PQconnectdbParams(keys, values, /*expand_dbname=*/1);
    if (PQstatus(conn_) != CONNECTION_OK) {
      std::string why = PQerrorMessage(conn_);
      while (!why.empty() && (why.back() == '\n' || why.back() == ' ')) why.pop_back();
      PQfinish(conn_);
      conn_ = nullptr;
      throw DatabaseUnavailable(describe() + ": cannot connect to the job database: " + why);
    }
    // Notices (CREATE ... IF NOT EXISTS says "already exists, skipping") are not for the server's log.
    PQsetNoticeProcessor(
        conn_, [](void*, const char*) {}, nullptr);
  }

  [[noreturn]] void fail(PGresult* res, const std::string& what) {
    std::string why = res ? PQresultErrorMessage(res) : PQerrorMessage(conn_);
    while (!why.empty() && (why.back() == '\n' || why.back() == ' ')) why.pop_back();
    const char* state = res ? PQresultErrorField(res, PG_DIAG_SQLSTATE) : nullptr;
    const std::string code = state ? state : "";
    const std::string message =
        describe() + ": PostgreSQL refused " + (what.size() > 80 ? what.substr(0, 77) + "..." : what) + ": " + why;
    // Class 08: connection exceptions; 57P: the server shutting down; 53100: disk full.
    if (PQstatus(conn_) != CONNECTION_OK || code.rfind("08", 0) == 0 || code.rfind("57P", 0) == 0)
      throw DatabaseUnavailable(message);
    if (code == "53100") throw storage_full(message + " (no space left for the job database)");
    throw io_error(message);
  }

  std::recursive_mutex mutex_;
  PGconn* conn_ = nullptr;
  std::string url_;
  bool in_transaction_ = false;
};

}  // namespace

std::unique_ptr<SqlDatabase> open_sqlite(const std::string& path) {
  return std::make_unique<SqliteDatabase>(path);
}

std::unique_ptr<SqlDatabase> open_postgres(const std::string& url) {
  return std::make_unique<PostgresDatabase>(url);
}

}  // namespace voxeld::jobs
