// Where a data-parallel training rank finds its peers: world size, rank and the rendezvous address, from the
// command line or torchrun's environment (WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT). No LibTorch here: the CLI
// and the job runner parse and check these; net/data_parallel.h connects.
#pragma once

#include <string>

namespace voxeld {

struct DistributedOptions {
  int world_size = 1;  // ranks in all; 1: no process group
  int rank = 0;        // this process's, in [0, world_size)
  std::string master_addr = "127.0.0.1";
  int master_port = 29500;  // rank 0 serves the rendezvous store here
  // Seconds a rank waits for the others: at the rendezvous, and in every collective (rank 0 validates and
  // checkpoints while the others wait in their next one). A dead peer is seen at once (its sockets close).
  double timeout_seconds = 600;
  bool enabled() const { return world_size > 1; }
};

// "HOST:PORT" (a bracketed IPv6 [::1]:PORT too) into addr and port; throws invalid_input naming the value.
void parse_master(const std::string& value, DistributedOptions& options);

// Checks the ranges (world size >= 1, rank in [0, world size), port in [1, 65535], timeout > 0) and throws
// invalid_input naming the first bad value and where it came from.
void validate(const DistributedOptions& options);

// Fills what the command line left unset from torchrun's variables; names the variable in an error.
// Returns whether any was set.
bool read_distributed_environment(DistributedOptions& options, bool world_size_given, bool rank_given,
                                  bool master_given);

// The options of a rank from the command line (world_size / rank < 0 and master empty where not given), then
// torchrun's variables, then the defaults; checked (validate), and a world of several ranks needs a rank.
DistributedOptions resolve_distributed(int world_size, int rank, const std::string& master, double timeout_seconds);

}  // namespace voxeld
