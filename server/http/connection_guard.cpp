#include "http/connection_guard.h"

#include <dirent.h>
#include <netinet/in.h>
#include <poll.h>
#include <strings.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <string>

#include "http/api_error.h"
#include "http/tcp_counters.h"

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

const char* reason_phrase(int status) {
  switch (status) {
    case 400: return "Bad Request";
    case 401: return "Unauthorized";
    case 403: return "Forbidden";
    case 404: return "Not Found";
    case 409: return "Conflict";
    case 413: return "Payload Too Large";
    case 414: return "URI Too Long";
    case 415: return "Unsupported Media Type";
    case 431: return "Request Header Fields Too Large";
    case 422: return "Unprocessable Entity";
    case 429: return "Too Many Requests";
    case 500: return "Internal Server Error";
    case 503: return "Service Unavailable";
    case 507: return "Insufficient Storage";
    default: return "Error";
  }
}

// An HTTP/1.1 answer as bytes on the wire, for the answers written past httplib (its Content-Length counted from
// the body, 'Connection: close' always).
std::string wire_response(int status, const httplib::Headers& headers, const std::string& body) {
  std::string out = "HTTP/1.1 " + std::to_string(status) + " " + reason_phrase(status) + "\r\n";
  for (const auto& [name, value] : headers) {
    if (strcasecmp(name.c_str(), "Content-Length") != 0 && strcasecmp(name.c_str(), "Connection") != 0)
      out += name + ": " + value + "\r\n";
  }
  return out + "Content-Length: " + std::to_string(body.size()) + "\r\nConnection: close\r\n\r\n" + body;
}

uint64_t bytes_received(int fd) {
  return tcp_bytes_received(fd);
}

// The connection shut down, then a dead socket put in its place (see the header): fails every later read and write.
void cut_socket(int fd) {
  ::shutdown(fd, SHUT_RDWR);
  const int dead = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (dead < 0) return;
  dup2(dead, fd);
  close(dead);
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
  double bytes = 0;                // of the body received so far, or of the answer being written
  uint64_t received_at_phase = 0;  // the kernel's count of bytes received when the phase began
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
    c->received_at_phase = bytes_received(fd);
    found = c;
  }
  closedir(dir);
  if (found) open_[found->inode] = found;
  return found;
}

namespace {
// A short 503 and the socket shut down, so httplib's task for it ends at once (it closes the socket).
void refuse_connection(int fd, const std::string& why) {
  const std::string busy = wire_response(503, {{"Content-Type", "application/json"}, {"Retry-After", "1"}},
                                         error_body(ErrorType::Unavailable, why).dump() + "\n");
  ssize_t ignored = send(fd, busy.data(), busy.size(), MSG_NOSIGNAL | MSG_DONTWAIT);
  (void)ignored;
  ::shutdown(fd, SHUT_RDWR);
}
}  // namespace

void ConnectionGuard::enqueue(std::function<void()> fn) {
  // Nothing may escape to httplib's accept loop: an exception there ends it, and the server then hangs for good.
  try {
    std::unique_lock<std::mutex> lock(mutex_);
    std::shared_ptr<Connection> c = track_new_socket();
    if (static_cast<int>(open_.size()) > options_.max_connections && c) {
      refuse_connection(c->fd, "too many connections; try again");
      open_.erase(c->inode);
      lock.unlock();
      fn();
      return;
    }
    tasks_.emplace_back(std::move(fn), c);
    // More tasks waiting than threads idle: an idle thread that has not woken yet is already some task's, so
    // counting it again left a burst of new connections queued behind kept-alive ones until their header deadline
    // cut them (3 of 16 clients at a soak's start).
    if (static_cast<int>(tasks_.size()) > idle_ && running_threads_ < options_.max_connections + 1) {
      ++running_threads_;
      try {
        std::thread([this] { worker(); }).detach();
      } catch (const std::exception& e) {
        // No thread to be had (a pid limit, memory): counted only once it runs, and this connection, which no idle
        // thread would take, is refused now rather than left waiting.
        --running_threads_;
        if (static_cast<int>(tasks_.size()) > idle_) {
          std::function<void()> task = std::move(tasks_.back().first);
          tasks_.pop_back();
          if (c) {
            refuse_connection(c->fd, "the server cannot start a thread for this connection; try again");
            open_.erase(c->inode);
          }
          lock.unlock();
          note_refusal(e.what());
          task();
          return;
        }
      }
    }
    wake_.notify_one();
  } catch (const std::exception& e) {
    note_refusal(e.what());
  }
}

void ConnectionGuard::note_refusal(const char* why) {
  // Once a second at most: a burst of refusals must not flood the log.
  static std::atomic<double> last{0};
  const double now = now_seconds();
  if (now - last.load() < 1) return;
  last = now;
  std::fprintf(stderr, "voxeld: a connection refused with 503: %s\n", why);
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
    watchdog_wake_.wait_for(lock, std::chrono::milliseconds(200));
    const double now = now_seconds();
    for (auto& [inode, c] : open_) {
      std::lock_guard<std::mutex> phase_lock(c->mutex);
      if (c->cut) continue;
      const double elapsed = now - c->since, grace = options_.header_seconds;
      bool late = false;
      // Headers are read in the Headers phase, and a kept-alive connection's next ones while in Writing.
      if ((c->phase == Phase::Headers || c->phase == Phase::Writing) && inode_of(c->fd) == inode) {
        const uint64_t sent = bytes_received(c->fd) - c->received_at_phase;
        // What a body sent right behind the headers can add before httplib reads it is bounded by the socket's
        // receive buffer (Linux grows it to 6 MiB); a flood of headers, which httplib reads as it comes, is not.
        const uint64_t allowed = options_.max_header_bytes + (8u << 20);
        if (sent > allowed) {
          if (c->phase == Phase::Headers) {
            const std::string answer = wire_response(
                431, {{"Content-Type", "application/json"}},
                error_body(ErrorType::HeadersTooLarge, "the request line and headers are over " +
                                                           std::to_string(options_.max_header_bytes) + " bytes")
                        .dump() +
                    "\n");
            ssize_t ignored = send(c->fd, answer.data(), answer.size(), MSG_NOSIGNAL | MSG_DONTWAIT);
            (void)ignored;
          }
          cut_socket(c->fd);
          c->cut = true;
          continue;
        }
      }
      switch (c->phase) {
        case Phase::Headers: late = elapsed > grace; break;
        // What has arrived, not what was claimed: past the grace, the average rate since it must be kept.
        case Phase::Body:
          late = elapsed > grace && c->bytes < options_.min_body_bytes_per_second * (elapsed - grace);
          break;
        case Phase::Writing: late = elapsed > grace + c->bytes / options_.min_body_bytes_per_second; break;
        case Phase::Handling:
        case Phase::Streaming: continue;
      }
      // The fd still the same socket (not closed and reused), then shut down: httplib's read or write fails and
      // the thread goes back to the pool.
      if (late && inode_of(c->fd) == inode) {
        cut_socket(c->fd);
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
  if (phase == Phase::Writing) c->received_at_phase = bytes_received(c->fd);
}
}  // namespace

void ConnectionGuard::headers_read(bool body_follows) {
  set_phase(body_follows ? Phase::Body : Phase::Handling);
}
void ConnectionGuard::body_received(size_t bytes_so_far) {
  auto c = std::static_pointer_cast<ConnectionGuard::Connection>(current_connection);
  if (!c) return;
  std::lock_guard<std::mutex> lock(c->mutex);
  c->bytes = static_cast<double>(bytes_so_far);  // the phase's start stays: the rate is over the whole body
}

void ConnectionGuard::answer_and_close(const httplib::Response& res) {
  auto c = std::static_pointer_cast<ConnectionGuard::Connection>(current_connection);
  if (!c) return;
  const std::string out = wire_response(res.status, res.headers, res.body);
  {
    std::lock_guard<std::mutex> lock(c->mutex);
    c->phase = Phase::Handling;  // the drain below is bounded by itself
    c->cut = true;
  }
  for (size_t sent = 0; sent < out.size();) {
    const ssize_t n = send(c->fd, out.data() + sent, out.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) break;
    sent += static_cast<size_t>(n);
  }
  // A lingering close: the answer is complete (FIN), then what the client still sends is read and dropped for a
  // moment, so a client that writes its whole body before reading (httplib's, Python's) reads the answer instead of
  // a reset. Bounded: 2 s or 16 MiB, whichever comes first; nothing is kept.
  ::shutdown(c->fd, SHUT_WR);
  const double until = now_seconds() + 2.0;
  char sink[65536];
  for (size_t dropped = 0; dropped < (16u << 20) && now_seconds() < until;) {
    pollfd p{c->fd, POLLIN, 0};
    if (poll(&p, 1, 100) <= 0) continue;
    const ssize_t n = recv(c->fd, sink, sizeof(sink), 0);
    if (n <= 0) break;  // the client closed: all it sent is read
    dropped += static_cast<size_t>(n);
  }
  ::shutdown(c->fd, SHUT_RDWR);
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
