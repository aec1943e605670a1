// httplib's server with the connection's byte stream owned by voxeld. Debian's httplib 0.11.4 reads each request
// of a kept-alive connection through a stream of its own and drops what that stream read ahead, so a second
// request pipelined in the same TCP segment as the first was lost with its connection; and it reads a chunk size
// with strtoul, so "-10" read as a size near 2^64 and the request waited for its body-rate deadline. Here one
// stream lasts the whole connection (what is read ahead waits for the next request), and a chunked body's framing
// is checked byte by byte as httplib reads it (RFC 9112 7.1): a bad chunk line fails the read at once.
#pragma once

#include <httplib.h>

#include <string>

namespace voxeld::http {

class FramedServer : public httplib::Server {
 public:
  // Called from the pre-routing handler (the calling thread's connection, its headers just read): the body that
  // follows is chunked, and its framing is checked from the next byte on.
  static void expect_chunked_body();
  // Called from the pre-routing handler: this request was parsed. An answer httplib writes to one that was not (a
  // 400 or 414 from its parser) closes the connection after it: what follows cannot be trusted to start a request.
  static void request_routed();
  // Why the calling thread's connection stopped reading its body, or "" (a read that failed for another reason).
  static std::string body_framing_error();

 private:
  bool process_and_close_socket(socket_t sock) override;
};

}  // namespace voxeld::http
