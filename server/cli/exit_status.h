// How every voxeld subcommand ends on an error, for voxeld-core (server/main.cpp) and the front (server/front.cpp).
#pragma once

#include <cstdio>
#include <exception>

#include "common/error.h"

namespace voxeld::cli {

// Runs a subcommand: a voxeld::Error prints "voxeld: error: ..." and exits 2 for bad input (or too large), 1
// otherwise; any other exception is an internal error (1).
template <class Run>
int run_reporting_errors(Run&& run) {
  try {
    return run();
  } catch (const Error& e) {
    std::fprintf(stderr, "voxeld: error: %s\n", e.what());
    const auto kind = e.kind();
    return kind == Error::Kind::InvalidInput || kind == Error::Kind::TooLarge ? 2 : 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "voxeld: internal error: %s\n", e.what());
    return 1;
  }
}

}  // namespace voxeld::cli
