#include "http/connection_guard.h"

#include <dirent.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <string>

namespace voxeld::http {

namespace {

double now_seconds() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

int local_port(int fd) {
  sockaddr_storage addr{};
  socklen_t length = sizeof(addr);
  if (getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &length) != 0) return -1;
  if (addr.ss_family == AF_INET) return ntohs(reinterpret_cast<sockaddr_in*>(&addr)->sin_port);
  if (addr.ss_family == AF_INET6) return ntohs(reinterpret_cast<sockaddr_in6*>(&addr)->sin6_port);
  return -1;
}

bool connected(int fd) {
  sockaddr_storage addr{};
  socklen_t length = sizeof(addr);
  return getpeername(fd, reinterpret_cast<sockaddr*>(&addr), &length) == 0;
}

unsigned long inode_of(int fd) {
  struct stat st {};
  if (fstat(fd, &st) != 0 || !S_ISSOCK(st.st_mode)) return 0;
  return static_cast<unsigned long>(st.st_ino);
}

}  // namespace

enum class Phase { Headers, Body, Handling, Writing, Streaming };

struct ConnectionGuard::Connection {
  int fd = -1;
  unsigned long inode = 0;
  std::mutex mutex;
  Phase phase = Phase::Headers;
  double since = 0;
  double bytes = 0;  // of the body to come, or of the answer being written
  bool cut = false;
};

namespace {
thread_local std::shared_ptr<void> current_connection;  // the calling worker's connection (ConnectionGuard's type)
}

ConnectionGuard::ConnectionGuard(const ConnectionGuardOptions& options, std::function<int()> port)
    : options_(options), port_(std::move(port)) {
  watchdog_ = std::thread([this] { watchdog(); });
}

ConnectionGuard::~ConnectionGuard() {
  shutdown();
}

std::shared_ptr<ConnectionGuard::Connection> ConnectionGuard::track_new_socket() {
  // Called with mutex_ held, on the accept thread, right after accept(): the one connected socket on our port that
  // is not tracked yet is the new connection.
  const int port = port_();
  DIR* dir = opendir("/proc/self/fd");
  if (dir == nullptr) return nullptr;
  std::shared_ptr<Connection> found;
  while (dirent* entry = readdir(dir)) {
    if (entry->d_name[0] < '0' || entry->d_name[0] > '9') continue;
    const int fd = std::atoi(entry->d_name);
    if (fd == dirfd(dir)) continue;
    const unsigned long inode = inode_of(fd);
    if (inode == 0 || open_.count(inode) > 0) continue;
    if (local_port(fd) != port || !connected(fd)) continue;
    auto c = std::make_shared<Connection>();
    c->fd = fd;
    c->inode = inode;
    c->since = now_seconds();
    found = c;
  }
  closedir(dir);
  if (found) open_[found->inode] = found;
  return found;
}

void ConnectionGuard::enqueue(std::function<void()> fn) {
  std::unique_lock<std::mutex> lock(mutex_);
  std::shared_ptr<Connection> c = track_new_socket();
  if (static_cast<int>(open_.size()) > options_.max_connections && c) {
    // Over the cap: a short 503 and the socket shut down, so httplib's task ends at once (it closes the socket).
    static const char kBusy[] =
        "HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/json\r\nConnection: close\r\n"
        "Content-Length: 97\r\n\r\n"
        "{\"error\": {\"code\": 503, \"type\": \"unavailable\", \"message\": \"too many connections; try again\"}}\n";
    ssize_t ignored = send(c->fd, kBusy, sizeof(kBusy) - 1, MSG_NOSIGNAL | MSG_DONTWAIT);
    (void)ignored;
    ::shutdown(c->fd, SHUT_RDWR);
    open_.erase(c->inode);
    lock.unlock();
    fn();
    return;
  }
  tasks_.emplace_back(std::move(fn), std::move(c));
  // More tasks waiting than threads idle: an idle thread that has not woken yet is already some task's, so counting
  // it again left a burst of new connections queued behind kept-alive ones until their header deadline cut them
  // (3 of 16 clients at a soak's start).
  if (static_cast<int>(tasks_.size()) > idle_ && running_threads_ < options_.max_connections + 1) {
    ++running_threads_;
    std::thread([this] { worker(); }).detach();
  }
  wake_.notify_one();
}

void ConnectionGuard::worker() {
  std::unique_lock<std::mutex> lock(mutex_);
  while (true) {
    ++idle_;
    // Threads above the minimum leave after 30 s without work.
    const bool got = wake_.wait_for(lock, std::chrono::seconds(30), [this] { return stopping_ || !tasks_.empty(); });
    --idle_;
    if (tasks_.empty()) {
      if (stopping_ || (!got && running_threads_ > options_.min_threads)) {
        if (--running_threads_ == 0) stopped_.notify_all();
        return;
      }
      continue;
    }
    auto [fn, connection] = std::move(tasks_.front());
    tasks_.pop_front();
    lock.unlock();
    current_connection = connection;
    fn();  // httplib reads, answers (kept alive: again) and closes the socket
    current_connection.reset();
    lock.lock();
    if (connection) open_.erase(connection->inode);
  }
}

void ConnectionGuard::watchdog() {
  std::unique_lock<std::mutex> lock(mutex_);
  while (!stopping_) {
    watchdog_wake_.wait_for(lock, std::chrono::milliseconds(500));
    const double now = now_seconds();
    for (auto& [inode, c] : open_) {
      std::lock_guard<std::mutex> phase_lock(c->mutex);
      if (c->cut) continue;
      double limit = 0;
      switch (c->phase) {
        case Phase::Headers: limit = options_.header_seconds; break;
        case Phase::Body:
        case Phase::Writing: limit = options_.header_seconds + c->bytes / options_.min_body_bytes_per_second; break;
        case Phase::Handling:
        case Phase::Streaming: continue;
      }
      // The fd still the same socket (not closed and reused), then shut down: httplib's read or write fails and
      // the thread goes back to the pool.
      if (now - c->since > limit && inode_of(c->fd) == inode) {
        ::shutdown(c->fd, SHUT_RDWR);
        c->cut = true;
      }
    }
  }
}

void ConnectionGuard::shutdown() {
  std::unique_lock<std::mutex> lock(mutex_);
  stopping_ = true;
  wake_.notify_all();
  watchdog_wake_.notify_all();
  // In-flight connections finish first (httplib's stop() relies on that), then every worker has left.
  stopped_.wait(lock, [this] { return running_threads_ == 0; });
  lock.unlock();
  if (watchdog_.joinable()) watchdog_.join();
}

namespace {
void set_phase(Phase phase, size_t bytes = 0) {
  auto c = std::static_pointer_cast<ConnectionGuard::Connection>(current_connection);
  if (!c) return;
  std::lock_guard<std::mutex> lock(c->mutex);
  c->phase = phase;
  c->since = now_seconds();
  c->bytes = static_cast<double>(bytes);
}
}  // namespace

void ConnectionGuard::headers_read(size_t content_length) {
  set_phase(content_length > 0 ? Phase::Body : Phase::Handling, content_length);
}
void ConnectionGuard::handling() {
  set_phase(Phase::Handling);
}
void ConnectionGuard::answered(size_t response_bytes) {
  set_phase(Phase::Writing, response_bytes);
}
void ConnectionGuard::streaming() {
  set_phase(Phase::Streaming);
}

}  // namespace voxeld::http
