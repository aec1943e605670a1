// The kernel's own counters of a TCP socket, in a translation unit of their own: <linux/tcp.h> has the current
// struct tcp_info, and cannot be included beside <netinet/tcp.h> (which httplib includes, with an older one).
#pragma once

#include <cstdint>

namespace voxeld::http {

// Bytes received on the socket since it was opened (TCP_INFO's tcpi_bytes_received, Linux 4.1+); 0 where the
// kernel does not say.
uint64_t tcp_bytes_received(int fd);

}  // namespace voxeld::http
