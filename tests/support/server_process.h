// The real `voxeld serve` as a child of the test: started on a free loopback port (--port 0, the port read from
// what it prints), waited for until /ready answers 200 (or only until it listens), stopped with SIGTERM.
#pragma once

#include <httplib.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace voxeld::testing {

// A field of /proc/PID/status in KiB ("VmRSS", "VmPeak"); 0 where it cannot be read.
inline long proc_status_kib(pid_t pid, const std::string& field) {
  FILE* f = std::fopen(("/proc/" + std::to_string(pid) + "/status").c_str(), "r");
  if (f == nullptr) return 0;
  char line[256];
  long kib = 0;
  while (std::fgets(line, sizeof(line), f) != nullptr)
    if (std::string(line).rfind(field + ":", 0) == 0) kib = std::atol(line + field.size() + 1);
  std::fclose(f);
  return kib;
}

class ServerProcess {
 public:
  // cwd: the directory the server starts in (relative paths in args are relative to it); empty: the test's.
  // file_size_limit > 0: the server runs under that RLIMIT_FSIZE soft limit (a full disk, as files see it).
  // stderr_path: the server's standard error goes to this file (empty: the test's own).
  // in_child: run in the child before it becomes the server (limits, another user).
  explicit ServerProcess(const std::vector<std::string>& args, bool wait_ready = true, const std::string& cwd = "",
                         long file_size_limit = 0, const std::string& stderr_path = "",
                         const std::function<void()>& in_child = nullptr) {
    // A server may answer before it has read a body (413 from the headers) and close: a write to it then must be
    // an error for the test's client to report, not SIGPIPE killing the test.
    signal(SIGPIPE, SIG_IGN);
    int out[2];
    if (pipe(out) != 0) throw std::runtime_error("pipe");
    pid_ = fork();
    if (pid_ < 0) throw std::runtime_error("fork failed");
    if (pid_ == 0) {
      dup2(out[1], STDOUT_FILENO);
      close(out[0]);
      if (!stderr_path.empty()) {
        FILE* err = std::fopen(stderr_path.c_str(), "w");
        if (err == nullptr) _exit(126);
        dup2(fileno(err), STDERR_FILENO);
      }
      if (!cwd.empty() && chdir(cwd.c_str()) != 0) _exit(126);
      if (file_size_limit > 0) {
        rlimit limit{};
        getrlimit(RLIMIT_FSIZE, &limit);
        limit.rlim_cur = static_cast<rlim_t>(file_size_limit);
        if (setrlimit(RLIMIT_FSIZE, &limit) != 0) _exit(126);
      }
      if (in_child) in_child();
      std::vector<std::string> all = {VOXELD_BINARY, "serve", "--port", "0"};
      all.insert(all.end(), args.begin(), args.end());
      std::vector<char*> argv;
      for (auto& a : all) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv(argv[0], argv.data());
      _exit(127);
    }
    close(out[1]);
    FILE* f = fdopen(out[0], "r");
    char line[512];
    while (fgets(line, sizeof(line), f) != nullptr) {
      int port = 0;
      if (std::sscanf(line, "voxeld: listening on http://127.0.0.1:%d", &port) == 1) {
        port_ = port;
        break;
      }
    }
    // Keep draining the server's stdout so it never blocks on a full pipe.
    drain_ = std::thread([f] {
      char buffer[512];
      while (fgets(buffer, sizeof(buffer), f) != nullptr) {
      }
      fclose(f);
    });
    if (port_ == 0) throw std::runtime_error("the server printed no port");
    if (!wait_ready) return;
    httplib::Client c("127.0.0.1", port_);
    for (int i = 0; i < 300; ++i) {
      auto r = c.Get("/ready");
      if (r && r->status == 200) return;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    throw std::runtime_error("the server never became ready");
  }
  ~ServerProcess() {
    signal_and_wait(SIGTERM);
    if (drain_.joinable()) drain_.join();
  }
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  int port() const { return port_; }
  pid_t pid() const { return pid_; }
  httplib::Client client() const {
    httplib::Client c("127.0.0.1", port_);
    c.set_read_timeout(120, 0);
    return c;
  }
  // The exit status (waitpid's), or -1 when it had already stopped.
  int signal_and_wait(int sig) {
    if (pid_ <= 0) return -1;  // never kill(-1, ...): that signals every process we may signal
    kill(pid_, sig);
    int status = 0;
    waitpid(pid_, &status, 0);
    pid_ = -1;
    return status;
  }
  int stop_and_wait() { return signal_and_wait(SIGTERM); }

 private:
  pid_t pid_ = -1;
  int port_ = 0;
  std::thread drain_;
};

}  // namespace voxeld::testing
