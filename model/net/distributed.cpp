#include "net/distributed.h"

#include <cerrno>
#include <cstdlib>

#include "common/error.h"

namespace voxeld {

namespace {

long parse_integer(const std::string& text, const std::string& what) {
  if (text.empty()) throw invalid_input(what + ": empty, expected an integer");
  char* end = nullptr;
  errno = 0;
  const long value = std::strtol(text.c_str(), &end, 10);
  if (errno != 0 || end == text.c_str() || *end != '\0')
    throw invalid_input(what + ": '" + text + "' is not an integer");
  if (value < -1000000000L || value > 1000000000L) throw invalid_input(what + ": '" + text + "' is out of range");
  return value;
}

}  // namespace

void parse_master(const std::string& value, DistributedOptions& options) {
  const std::string what = "--master '" + value + "'";
  std::string host, port;
  if (!value.empty() && value.front() == '[') {  // [IPv6]:PORT
    const auto close = value.find(']');
    if (close == std::string::npos || close + 1 >= value.size() || value[close + 1] != ':')
      throw invalid_input(what + ": expected HOST:PORT ([ADDRESS]:PORT for IPv6)");
    host = value.substr(1, close - 1), port = value.substr(close + 2);
  } else {
    const auto colon = value.rfind(':');
    if (colon == std::string::npos || value.find(':') != colon)
      throw invalid_input(what + ": expected HOST:PORT ([ADDRESS]:PORT for IPv6)");
    host = value.substr(0, colon), port = value.substr(colon + 1);
  }
  if (host.empty()) throw invalid_input(what + ": no host before the port");
  options.master_addr = host;
  options.master_port = static_cast<int>(parse_integer(port, what + ": port"));
}

void validate(const DistributedOptions& o) {
  if (o.world_size < 1 || o.world_size > 4096)
    throw invalid_input("--world-size " + std::to_string(o.world_size) + ": must be in [1, 4096]");
  if (o.rank < 0 || o.rank >= o.world_size) {
    throw invalid_input("--rank " + std::to_string(o.rank) + ": must be in [0, " + std::to_string(o.world_size - 1) +
                        "] for --world-size " + std::to_string(o.world_size));
  }
  if (o.master_port < 1 || o.master_port > 65535)
    throw invalid_input("--master port " + std::to_string(o.master_port) + ": must be in [1, 65535]");
  if (o.master_addr.empty()) throw invalid_input("--master: no host");
  if (!(o.timeout_seconds > 0)) throw invalid_input("--dist-timeout: must be positive seconds");
}

bool read_distributed_environment(DistributedOptions& o, bool world_size_given, bool rank_given, bool master_given) {
  bool any = false;
  auto env = [&](const char* name) -> const char* {
    const char* v = std::getenv(name);
    if (v != nullptr) any = true;
    return v;
  };
  if (const char* v = env("WORLD_SIZE"); v != nullptr && !world_size_given)
    o.world_size = static_cast<int>(parse_integer(v, "$WORLD_SIZE"));
  if (const char* v = env("RANK"); v != nullptr && !rank_given) o.rank = static_cast<int>(parse_integer(v, "$RANK"));
  if (!master_given) {
    if (const char* v = env("MASTER_ADDR"); v != nullptr) {
      if (*v == '\0') throw invalid_input("$MASTER_ADDR: empty");
      o.master_addr = v;
    }
    if (const char* v = env("MASTER_PORT"); v != nullptr)
      o.master_port = static_cast<int>(parse_integer(v, "$MASTER_PORT"));
  }
  return any;
}

DistributedOptions resolve_distributed(int world_size, int rank, const std::string& master, double timeout_seconds) {
  DistributedOptions o;
  read_distributed_environment(o, world_size >= 0, rank >= 0, !master.empty());
  const bool rank_known = rank >= 0 || std::getenv("RANK") != nullptr;
  if (world_size >= 0) o.world_size = world_size;
  if (rank >= 0) o.rank = rank;
  if (!master.empty()) parse_master(master, o);
  o.timeout_seconds = timeout_seconds;
  if (o.world_size > 1 && !rank_known)
    throw invalid_input("--world-size " + std::to_string(o.world_size) + " needs --rank R (or $RANK)");
  validate(o);
  return o;
}

}  // namespace voxeld
