// The SQL engines the job store runs on, behind one small interface: SQLite (an embedded file, one server) and
// PostgreSQL through libpq (a server every replica of a cluster shares). Statements use PostgreSQL's $1, $2, ...
// placeholders on both (SQLite reads "$1" as a named parameter, bound by name here). Values go in typed and come
// back as text (NULL as an empty optional), which the row's accessors parse.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <variant>
#include <vector>

namespace voxeld::jobs {

using SqlValue = std::variant<std::nullptr_t, long, double, std::string>;

struct SqlRow {
  std::vector<std::optional<std::string>> cells;
  std::string text(size_t i) const { return cells.at(i).value_or(""); }
  long integer(size_t i) const;
  double real(size_t i) const;
};

class SqlDatabase {
 public:
  enum class Engine { Sqlite, Postgres };
  virtual ~SqlDatabase() = default;
  virtual Engine engine() const = 0;
  // "sqlite:PATH" or "postgresql://USER@HOST:PORT/DB": what a log line or /v1/cluster shows (no password).
  virtual std::string describe() const = 0;
  // One statement; throws Error (StorageFull where the disk refused the write, Io otherwise) or, where the server
  // cannot be reached, DatabaseUnavailable.
  virtual std::vector<SqlRow> query(const std::string& sql, const std::vector<SqlValue>& params = {}) = 0;
  // Several statements without parameters (a schema).
  virtual void script(const std::string& sql) = 0;
  // body inside one transaction that takes the write lock first (SQLite: BEGIN IMMEDIATE; PostgreSQL: BEGIN, the
  // rows body locks being its own), committed when body returns and rolled back when it throws.
  virtual void transaction(const std::function<void()>& body) = 0;
};

// The database server could not be reached (PostgreSQL down, restarting or unreachable): the HTTP edge answers 503.
struct DatabaseUnavailable : std::runtime_error {
  using std::runtime_error::runtime_error;
};

std::unique_ptr<SqlDatabase> open_sqlite(const std::string& path);
// url: a libpq connection URI (postgresql://...). Connects at once: throws DatabaseUnavailable when it cannot.
std::unique_ptr<SqlDatabase> open_postgres(const std::string& url);

// The password of a connection URI replaced by "***", for messages.
std::string redact_url(const std::string& url);

}  // namespace voxeld::jobs
