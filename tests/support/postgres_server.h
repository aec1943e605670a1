// A real PostgreSQL server for a test: initdb and postgres from Debian's postgresql package, in a directory of
// its own, on a free loopback port, as an unprivileged user (PostgreSQL refuses to run as root: under root the
// cluster belongs to `nobody`). Stopped (fast shutdown) and removed when the object goes.
#pragma once

#include <dirent.h>
#include <libpq-fe.h>
#include <netinet/in.h>
#include <pwd.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace voxeld::testing {

// Where initdb is: on PATH, else the newest /usr/lib/postgresql/N/bin. Empty when PostgreSQL is not installed.
inline std::string postgres_bin_dir() {
  for (const char* dir : {"/usr/local/bin", "/usr/bin"})
    if (access((std::string(dir) + "/initdb").c_str(), X_OK) == 0 &&
        access((std::string(dir) + "/postgres").c_str(), X_OK) == 0)
      return dir;
  std::string best;
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator("/usr/lib/postgresql", ec)) {
    const std::string bin = (e.path() / "bin").string();
    if (access((bin + "/initdb").c_str(), X_OK) == 0 && bin > best) best = bin;
  }
  return best;
}

inline int free_loopback_port() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof(a);
  if (bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0 ||
      getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
    close(fd);
    throw std::runtime_error("no free loopback port");
  }
  close(fd);
  return ntohs(a.sin_port);
}

class PostgresServer {
 public:
  // fsync: off for tests (PostgreSQL's own durability is not what they check), on for benchmarks.
  explicit PostgresServer(bool fsync = false) {
    bin_ = postgres_bin_dir();
    if (bin_.empty()) throw std::runtime_error("PostgreSQL is not installed (initdb not found)");
    char tmpl[] = "/tmp/voxeld-pg-XXXXXX";
    if (mkdtemp(tmpl) == nullptr) throw std::runtime_error("mkdtemp failed");
    dir_ = tmpl;
    chmod(dir_.c_str(), 0755);
    data_ = dir_ + "/data";
    mkdir(data_.c_str(), 0700);
    if (geteuid() == 0) {
      const passwd* nobody = getpwnam("nobody");
      if (nobody == nullptr) throw std::runtime_error("no user 'nobody' to run PostgreSQL as");
      uid_ = nobody->pw_uid, gid_ = nobody->pw_gid;
      if (chown(data_.c_str(), uid_, gid_) != 0 || chown(dir_.c_str(), uid_, gid_) != 0)
        throw std::runtime_error("cannot give " + dir_ + " to nobody");
    }
    if (run({bin_ + "/initdb", "-D", data_, "-U", "voxeld", "--auth=trust", "-E", "UTF8", "--no-sync"}, true) != 0)
      throw std::runtime_error("initdb failed in " + data_ + " (its output is in " + dir_ + "/initdb.log)");
    port_ = free_loopback_port();
    pid_ = spawn({bin_ + "/postgres", "-D", data_, "-p", std::to_string(port_), "-c", "listen_addresses=127.0.0.1",
                  "-c", "unix_socket_directories=" + dir_, "-c", std::string("fsync=") + (fsync ? "on" : "off"), "-c",
                  "max_connections=200"},
                 dir_ + "/postgres.log");
    const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    while (PQping(url("postgres").c_str()) != PQPING_OK) {
      if (std::chrono::steady_clock::now() > end || waitpid(pid_, nullptr, WNOHANG) == pid_)
        throw std::runtime_error("PostgreSQL did not start (see " + dir_ + "/postgres.log)");
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  }
  ~PostgresServer() {
    stop();
    std::error_code ec;
    std::filesystem::remove_all(dir_, ec);
  }
  PostgresServer(const PostgresServer&) = delete;
  PostgresServer& operator=(const PostgresServer&) = delete;

  std::string url(const std::string& database) const {
    return "postgresql://voxeld@127.0.0.1:" + std::to_string(port_) + "/" + database + "?connect_timeout=5";
  }
  // A new, empty database; its URL.
  std::string create_database(const std::string& name) const {
    PGconn* c = PQconnectdb(url("postgres").c_str());
    PGresult* r = PQexec(c, ("CREATE DATABASE " + name).c_str());
    const bool ok = PQresultStatus(r) == PGRES_COMMAND_OK;
    const std::string why = PQerrorMessage(c);
    PQclear(r);
    PQfinish(c);
    if (!ok) throw std::runtime_error("CREATE DATABASE " + name + ": " + why);
    return url(name);
  }
  void stop() {
    if (pid_ <= 0) return;
    kill(pid_, SIGINT);  // fast shutdown: open connections are closed
    waitpid(pid_, nullptr, 0);
    pid_ = 0;
  }
  // The server started again on the same port and data (after stop()).
  void restart() {
    stop();
    pid_ = spawn({bin_ + "/postgres", "-D", data_, "-p", std::to_string(port_), "-c", "listen_addresses=127.0.0.1",
                  "-c", "unix_socket_directories=" + dir_, "-c", "fsync=off", "-c", "max_connections=200"},
                 dir_ + "/postgres.log");
    const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    while (PQping(url("postgres").c_str()) != PQPING_OK && std::chrono::steady_clock::now() < end)
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  int port() const { return port_; }

 private:
  pid_t spawn(const std::vector<std::string>& args, const std::string& log) const {
    const pid_t pid = fork();
    if (pid < 0) throw std::runtime_error("fork failed");
    if (pid == 0) {
      setpgid(0, 0);  // a test's Ctrl-C reaches it through the test, not twice
      if (uid_ != 0 && (setgid(gid_) != 0 || setuid(uid_) != 0)) _exit(126);
      FILE* out = std::fopen(log.c_str(), "a");
      if (out != nullptr) dup2(fileno(out), 1), dup2(fileno(out), 2);
      std::vector<char*> argv;
      for (const std::string& a : args) argv.push_back(const_cast<char*>(a.c_str()));
      argv.push_back(nullptr);
      execv(argv[0], argv.data());
      _exit(127);
    }
    return pid;
  }
  int run(const std::vector<std::string>& args, bool quiet) const {
    const pid_t pid = spawn(args, quiet ? dir_ + "/initdb.log" : "/dev/stderr");
    int status = 0;
    waitpid(pid, &status, 0);
    return WIFEXITED(status) ? WEXITSTATUS(status) : 128;
  }

  std::string bin_, dir_, data_;
  uid_t uid_ = 0;
  gid_t gid_ = 0;
  int port_ = 0;
  pid_t pid_ = 0;
};

}  // namespace voxeld::testing
