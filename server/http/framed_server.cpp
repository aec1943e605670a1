#include "http/framed_server.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <memory>
#include <optional>
#include <vector>

#include "http/chunk_framing.h"

namespace voxeld::http {
namespace {

int poll_one(int fd, short events, long timeout_ms) {
  pollfd p{fd, events, 0};
  int r;
  do {
    r = ::poll(&p, 1, static_cast<int>(timeout_ms));
  } while (r < 0 && errno == EINTR);
  if (r <= 0) return r;
  // A hung-up or broken socket is "ready" too: the read or write that follows says what happened.
  return 1;
}

long to_ms(time_t sec, time_t usec) {
  return static_cast<long>(sec) * 1000 + static_cast<long>(usec) / 1000;
}

void address_of(int fd, bool peer, std::string& ip, int& port) {
  sockaddr_storage addr{};
  socklen_t len = sizeof(addr);
  const int r = peer ? getpeername(fd, reinterpret_cast<sockaddr*>(&addr), &len)
                     : getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  if (r != 0) return;
  char text[INET6_ADDRSTRLEN] = {0};
  if (addr.ss_family == AF_INET) {
    const auto* a = reinterpret_cast<const sockaddr_in*>(&addr);
    inet_ntop(AF_INET, &a->sin_addr, text, sizeof(text));
    port = ntohs(a->sin_port);
  } else if (addr.ss_family == AF_INET6) {
    const auto* a = reinterpret_cast<const sockaddr_in6*>(&addr);
    inet_ntop(AF_INET6, &a->sin6_addr, text, sizeof(text));
    port = ntohs(a->sin6_port);
  }
  ip = text;
}

// One connection's byte stream, for all its requests. httplib reads request lines and headers a byte at a time
// (so the stream's position after the headers is the body's first byte) and bodies in pieces of up to 4 KiB.
class ConnectionStream : public httplib::Stream {
 public:
  ConnectionStream(int fd, long read_timeout_ms, long write_timeout_ms)
      : fd_(fd), read_timeout_ms_(read_timeout_ms), write_timeout_ms_(write_timeout_ms), buffer_(16384) {}

  bool is_readable() const override { return buffered() > 0 || poll_one(fd_, POLLIN, read_timeout_ms_) > 0; }
  // As httplib's: writable in time, and the peer has not closed (an event stream's provider learns it here).
  bool is_writable() const override { return poll_one(fd_, POLLOUT, write_timeout_ms_) > 0 && peer_open(); }

  ssize_t read(char* ptr, size_t size) override {
    if (framing_ && framing_->failed()) return -1;
    if (buffered() == 0 && !fill()) return -1;
    size_t n = std::min(size, buffered());
    if (framing_) {
      n = framing_->accept(buffer_.data() + begin_, n);
      if (framing_->done()) framing_.reset();  // the rest is the next request's
      if (n == 0) return -1;                   // the framing broke at the first byte
    }
    std::memcpy(ptr, buffer_.data() + begin_, n);
    begin_ += n;
    return static_cast<ssize_t>(n);
  }

  ssize_t write(const char* ptr, size_t size) override {
    // An answer written before the request reached the routes (httplib's own 400 for a request line or headers it
    // cannot parse, its 414): what follows on the connection cannot be trusted to start a request.
    // (A "100 Continue" httplib sends before routing an Expect request is no answer.)
    if (!routed_ && !(size >= 12 && std::memcmp(ptr, "HTTP/1.1 100", 12) == 0)) unframed_ = true;
    if (!is_writable()) return -1;
    ssize_t n;
    do {
      n = ::send(fd_, ptr, size, MSG_NOSIGNAL);
    } while (n < 0 && errno == EINTR);
    return n;
  }

  void get_remote_ip_and_port(std::string& ip, int& port) const override { address_of(fd_, true, ip, port); }
  void get_local_ip_and_port(std::string& ip, int& port) const override { address_of(fd_, false, ip, port); }
  socket_t socket() const override { return fd_; }

  size_t buffered() const { return end_ - begin_; }
  // Waits up to timeout_ms for the next request's first byte (one may already be here, read ahead).
  bool next_request_arrives(long timeout_ms, const std::atomic<socket_t>& listening) const {
    if (buffered() > 0) return true;
    const auto until = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
    while (listening != INVALID_SOCKET) {
      const auto left =
          std::chrono::duration_cast<std::chrono::milliseconds>(until - std::chrono::steady_clock::now()).count();
      if (left <= 0) return false;
      // In slices, so a stopping server is seen within 100 ms.
      const int r = poll_one(fd_, POLLIN, std::min<long>(left, 100));
      if (r < 0) return false;
      if (r > 0) return true;
    }
    return false;
  }
  void start_request() {
    framing_.reset();
    routed_ = false;
  }
  void routed() { routed_ = true; }
  bool unframed() const { return unframed_; }
  void expect_chunked() { framing_.emplace(); }
  std::string framing_error() const { return framing_ && framing_->failed() ? framing_->error() : std::string(); }

 private:
  bool fill() {
    if (!is_readable()) return false;
    ssize_t n;
    do {
      n = ::recv(fd_, buffer_.data(), buffer_.size(), 0);
    } while (n < 0 && errno == EINTR);
    if (n <= 0) return false;
    begin_ = 0;
    end_ = static_cast<size_t>(n);
    return true;
  }

  bool peer_open() const {
    if (buffered() > 0 || poll_one(fd_, POLLIN, 0) <= 0) return true;
    char byte;
    ssize_t n;
    do {
      n = ::recv(fd_, &byte, 1, MSG_PEEK | MSG_DONTWAIT);
    } while (n < 0 && errno == EINTR);
    return n > 0 || (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK));
  }

  int fd_;
  long read_timeout_ms_, write_timeout_ms_;
  std::vector<char> buffer_;
  size_t begin_ = 0, end_ = 0;
  std::optional<ChunkFraming> framing_;  // while a chunked body is read
  bool routed_ = false;                  // this request's headers were parsed and reached the routes
  bool unframed_ = false;                // an answer was written to a request that never did
};

thread_local ConnectionStream* current_stream = nullptr;

}  // namespace

void FramedServer::expect_chunked_body() {
  if (current_stream != nullptr) current_stream->expect_chunked();
}

void FramedServer::request_routed() {
  if (current_stream != nullptr) current_stream->routed();
}

std::string FramedServer::body_framing_error() {
  return current_stream != nullptr ? current_stream->framing_error() : std::string();
}

// httplib's own loop (process_server_socket_core), over one stream for the whole connection.
bool FramedServer::process_and_close_socket(socket_t sock) {
  ConnectionStream stream(sock, to_ms(read_timeout_sec_, read_timeout_usec_),
                          to_ms(write_timeout_sec_, write_timeout_usec_));
  current_stream = &stream;
  bool ok = false;
  for (size_t left = keep_alive_max_count_; left > 0 && svr_sock_ != INVALID_SOCKET &&
                                            stream.next_request_arrives(keep_alive_timeout_sec_ * 1000, svr_sock_);
       --left) {
    stream.start_request();
    bool connection_closed = false;
    ok = process_request(stream, left == 1, connection_closed, nullptr);
    if (stream.unframed()) {
      // Answered without being parsed: the rest is not read as requests. A lingering close (the answer, then what
      // the client still sends dropped for 2 s at most) lets it read the answer instead of a reset.
      ::shutdown(sock, SHUT_WR);
      const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(2);
      char sink[65536];
      for (size_t dropped = 0; dropped < (16u << 20) && std::chrono::steady_clock::now() < until;) {
        if (poll_one(sock, POLLIN, 100) <= 0) continue;
        const ssize_t n = ::recv(sock, sink, sizeof(sink), 0);
        if (n <= 0) break;
        dropped += static_cast<size_t>(n);
      }
      break;
    }
    if (!ok || connection_closed) break;
  }
  current_stream = nullptr;
  ::shutdown(sock, SHUT_RDWR);
  ::close(sock);
  return ok;
}

}  // namespace voxeld::http
