// A raw loopback connection to the server, for clients that misbehave on purpose (slow, chunked, hostile bytes).
#pragma once

#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <stdexcept>
#include <string>

namespace voxeld::testing {

class RawConnection {
 public:
  explicit RawConnection(int port) {
    fd_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(static_cast<uint16_t>(port));
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (connect(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) throw std::runtime_error("connect");
  }
  ~RawConnection() { close(fd_); }
  RawConnection(const RawConnection&) = delete;
  RawConnection& operator=(const RawConnection&) = delete;

  bool send_text(const std::string& s) { return ::send(fd_, s.data(), s.size(), MSG_NOSIGNAL) == ssize_t(s.size()); }
  // Sends what the socket takes within `seconds` (the server may stop reading); the bytes sent.
  size_t send_within(const std::string& s, double seconds) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    size_t sent = 0;
    while (sent < s.size() && std::chrono::steady_clock::now() < end) {
      pollfd p{fd_, POLLOUT, 0};
      if (poll(&p, 1, 50) <= 0) continue;
      if (p.revents & (POLLERR | POLLHUP)) break;
      const ssize_t n = ::send(fd_, s.data() + sent, s.size() - sent, MSG_NOSIGNAL | MSG_DONTWAIT);
      if (n <= 0) break;
      sent += static_cast<size_t>(n);
    }
    return sent;
  }
  // What the server has sent so far, without waiting.
  std::string read_available() {
    std::string said;
    char buffer[4096];
    while (true) {
      const ssize_t n = recv(fd_, buffer, sizeof(buffer), MSG_DONTWAIT);
      if (n <= 0) break;
      said.append(buffer, static_cast<size_t>(n));
    }
    return said;
  }
  // One whole response (headers and a Content-Length body) within `seconds`; what arrived when it ran out.
  std::string read_response(double seconds) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    std::string said;
    while (std::chrono::steady_clock::now() < end) {
      const size_t head = said.find("\r\n\r\n");
      if (head != std::string::npos) {
        size_t length = 0;
        const size_t at = said.find("Content-Length: ");
        if (at != std::string::npos && at < head) length = std::stoul(said.substr(at + 16));
        if (said.size() >= head + 4 + length) return said.substr(0, head + 4 + length);
      }
      pollfd p{fd_, POLLIN, 0};
      if (poll(&p, 1, 50) <= 0) continue;
      char buffer[65536];
      const ssize_t n = recv(fd_, buffer, sizeof(buffer), 0);
      if (n <= 0) break;
      said.append(buffer, static_cast<size_t>(n));
    }
    return said;
  }
  // Whether the server closed the connection (recv sees the end or a reset) within `seconds`; what it sent first.
  bool closed_within(double seconds, std::string* said = nullptr) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    while (std::chrono::steady_clock::now() < end) {
      pollfd p{fd_, POLLIN, 0};
      if (poll(&p, 1, 50) > 0) {
        char buffer[4096];
        const ssize_t n = recv(fd_, buffer, sizeof(buffer), 0);
        if (n <= 0) return true;
        if (said) said->append(buffer, static_cast<size_t>(n));
      }
    }
    return false;
  }

 private:
  int fd_ = -1;
};

}  // namespace voxeld::testing
