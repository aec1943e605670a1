// `voxeld train --local-ranks N`: N data-parallel ranks on this machine, each this same command as a child process
// with --world-size N --rank R --master 127.0.0.1:PORT (a free port) in place of --local-ranks; only rank 0 keeps
// --progress-file. SIGTERM / SIGINT are passed on to every rank (they stop together at one step, rank 0
// checkpoints); a rank that fails makes the others fail at their next collective, and any still running
// dist_timeout + 30 s later are killed. Exits with the first failing rank's status, 3 when all stopped on request.
#pragma once

#include <string>
#include <vector>

namespace voxeld::cli {

int run_local_ranks(const std::vector<std::string>& argv, int ranks, double dist_timeout_seconds);

// The command line a rank runs: argv without --local-ranks (and, past rank 0, without --progress-file), with the
// rank's options added. argv[0] is replaced by `binary`.
std::vector<std::string> rank_command(const std::vector<std::string>& argv, const std::string& binary, int ranks,
                                      int rank, int port);

}  // namespace voxeld::cli
