// The HTTP server's connections kept from starving each other. httplib gives each connection a thread of a fixed
// pool for as long as it lasts and only bounds each read (a byte every 2 s never trips it), so four slow clients
// once held all four threads and /health stopped answering. ConnectionGuard is httplib's task queue instead:
//   - a thread for every connection, started when more wait than threads are idle (up to max_connections; idle ones
//   above
//     min_threads leave after a while), so a held connection never delays another;
//   - deadlines by phase, enforced by a watchdog that shuts the socket down: the request line and headers within
//     header_seconds of the connection (or of the previous answer on a kept-alive one); a body, chunked or not, as
//     it arrives: after a grace of header_seconds it must have come at min_body_bytes_per_second on average since
//     the grace (what a client claims in Content-Length buys no time); an answer written at that rate after the
//     same grace; a handler that runs (a detection in the queue) or a response that streams (server-sent events)
//     has none;
//   - beyond max_connections a new connection gets a 503 and is closed, and so does one no thread can be started
//     for (a pid or memory limit);
//   - more than max_header_bytes received while headers are read: a 431 and the connection cut.
// A connection is cut by shutting its socket down and putting a dead socket in its place (dup2): httplib's next
// read or write fails at once, however fast the client sends (after a bare shutdown Linux went on delivering what
// arrived), and httplib's own close closes the stand-in.
// httplib hands the queue only a closure, not the socket, so the guard finds each new socket in /proc/self/fd (the
// one connected socket on the server's port it has not seen) as the accept thread enqueues it.
#pragma once

#include <httplib.h>

#include <atomic>
#include <condition_variable>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <thread>

namespace voxeld::http {

struct ConnectionGuardOptions {
  int min_threads = 4;
  int max_connections = 256;
  double header_seconds = 10;
  double min_body_bytes_per_second = 256 * 1024;
  // Request line and headers at most: the routes answer 431 past it once headers are read; while they are read,
  // the kernel's count of bytes received (TCP_INFO) may pass it by 8 MiB (what a body behind them can add) before
  // the connection gets a 431 and is cut. 389 MB of headers were once read for 40 s and kept +690 MB.
  size_t max_header_bytes = 64 * 1024;
};

class ConnectionGuard : public httplib::TaskQueue {
 public:
  // port: the server's listening port, read when connections arrive (it is known once the server is bound).
  ConnectionGuard(const ConnectionGuardOptions& options, std::function<int()> port);
  ~ConnectionGuard() override;

  void enqueue(std::function<void()> fn) override;
  void shutdown() override;

  // Phases of the calling thread's connection, called by the routes: headers read (with a body to come or not),
  // the body's bytes so far as the route reads it, the handler running, the answer being written, a response that
  // streams for as long as it lasts.
  static void headers_read(bool body_follows);
  static void body_received(size_t bytes_so_far);
  static void handling();
  static void answered(size_t response_bytes);
  static void streaming();
  // A request answered without reading its body (refused from its headers, or past the body limit): the answer is
  // written here with 'Connection: close', what the client still sends is dropped for at most 2 s (16 MiB), and the
  // connection is shut down, so the rest of the body is never taken for a next request (httplib would keep the
  // connection alive; its own write of the answer then fails quietly, and it closes the socket). Without a tracked
  // connection, httplib writes the answer as usual.
  static void answer_and_close(const httplib::Response& res);

  struct Connection;  // one accepted socket and its phase

 private:
  void worker();
  static void note_refusal(const char* why);
  void watchdog();
  std::shared_ptr<Connection> track_new_socket();

  ConnectionGuardOptions options_;
  std::function<int()> port_;
  mutable std::mutex mutex_;
  std::condition_variable wake_, watchdog_wake_, stopped_;
  std::deque<std::pair<std::function<void()>, std::shared_ptr<Connection>>> tasks_;
  std::map<unsigned long, std::shared_ptr<Connection>> open_;  // by socket inode
  int idle_ = 0, running_threads_ = 0;  // workers are detached; shutdown() waits for running_threads_ == 0
  bool stopping_ = false;
  std::thread watchdog_;
};

}  // namespace voxeld::http
