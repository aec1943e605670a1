#include "cli/local_ranks.h"

#include <netinet/in.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <thread>

#include "cli/job_progress.h"
#include "common/error.h"

namespace voxeld::cli {

namespace {

// A port nobody listens on now (the kernel's pick), for rank 0's store. Another process could take it before
// rank 0 binds it; rank 0 then fails at once with the address in its error.
int free_loopback_port() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) throw io_error("--local-ranks: cannot open a socket to find a free port");
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t length = sizeof(addr);
  const bool ok = bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) == 0 &&
                  getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &length) == 0;
  close(fd);
  if (!ok) throw io_error("--local-ranks: cannot find a free loopback port");
  return ntohs(addr.sin_port);
}

// Whether argv[i] is option `name` ("--name VALUE" or "--name=VALUE"); sets how many entries it spans.
bool is_option(const std::vector<std::string>& argv, size_t i, const std::string& name, size_t& span) {
  if (argv[i] == name) {
    span = i + 1 < argv.size() ? 2 : 1;
    return true;
  }
  if (argv[i].rfind(name + "=", 0) == 0) {
    span = 1;
    return true;
  }
  return false;
}

}  // namespace

std::vector<std::string> rank_command(const std::vector<std::string>& argv, const std::string& binary, int ranks,
                                      int rank, int port) {
  std::vector<std::string> out = {binary};
  for (size_t i = 1; i < argv.size();) {
    size_t span = 1;
    if (is_option(argv, i, "--local-ranks", span) || (rank != 0 && is_option(argv, i, "--progress-file", span))) {
      i += span;
      continue;
    }
    out.push_back(argv[i]);
    ++i;
  }
  out.insert(out.end(), {"--world-size", std::to_string(ranks), "--rank", std::to_string(rank), "--master",
                         "127.0.0.1:" + std::to_string(port)});
  return out;
}

int run_local_ranks(const std::vector<std::string>& argv, int ranks, double dist_timeout_seconds) {
  install_stop_handler();
  std::error_code ec;
  std::string binary = std::filesystem::read_symlink("/proc/self/exe", ec).string();
  if (ec) binary = argv.at(0);
  const int port = free_loopback_port();
  std::fprintf(stderr, "starting %d local ranks (rendezvous at 127.0.0.1:%d)\n", ranks, port);
  const pid_t parent = getpid();
  std::vector<pid_t> children;
  for (int r = 0; r < ranks; ++r) {
    std::vector<std::string> command = rank_command(argv, binary, ranks, r, port);
    const pid_t pid = fork();
    if (pid < 0) {
      for (pid_t c : children) kill(c, SIGKILL);
      throw io_error("--local-ranks: fork failed");
    }
    if (pid == 0) {
      // A rank outlives no launcher: if this process dies, the rank is told to stop (and checkpoints on rank 0).
      prctl(PR_SET_PDEATHSIG, SIGTERM);
      if (getppid() != parent) _exit(1);
      std::vector<char*> args;
      for (auto& a : command) args.push_back(a.data());
      args.push_back(nullptr);
      execv(binary.c_str(), args.data());
      std::fprintf(stderr, "voxeld: error: --local-ranks: cannot run %s\n", binary.c_str());
      _exit(127);
    }
    children.push_back(pid);
  }

  using Clock = std::chrono::steady_clock;
  std::vector<int> status(children.size(), -1);  // exit status once exited
  size_t running = children.size();
  bool forwarded = false;
  int first_failure = 0;
  Clock::time_point kill_at = Clock::time_point::max();
  while (running > 0) {
    int raw = 0;
    const pid_t pid = waitpid(-1, &raw, WNOHANG);
    if (pid > 0) {
      for (size_t r = 0; r < children.size(); ++r) {
        if (children[r] != pid) continue;
        status[r] = WIFEXITED(raw) ? WEXITSTATUS(raw) : 128 + (WIFSIGNALED(raw) ? WTERMSIG(raw) : 0);
        --running;
        if (status[r] != 0 && status[r] != kExitCancelled) {
          if (first_failure == 0) {
            first_failure = status[r];
            std::fprintf(stderr, "voxeld: rank %zu exited with status %d; stopping the others\n", r, status[r]);
            // They see the lost peer at their next collective; any still running after the timeout is killed.
            kill_at = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                         std::chrono::duration<double>(dist_timeout_seconds + 30));
          }
        }
      }
      continue;
    }
    if (stop_requested() && !forwarded) {
      for (size_t r = 0; r < children.size(); ++r)
        if (status[r] < 0) kill(children[r], SIGTERM);
      forwarded = true;
    }
    if (Clock::now() > kill_at) {
      for (size_t r = 0; r < children.size(); ++r)
        if (status[r] < 0) kill(children[r], SIGKILL);
      kill_at = Clock::time_point::max();
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  if (first_failure != 0) return first_failure;
  for (int s : status)
    if (s == kExitCancelled) return kExitCancelled;
  return 0;
}

}  // namespace voxeld::cli
