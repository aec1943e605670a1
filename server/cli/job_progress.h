// How a command run as a server job talks to its parent: a progress file (JSON, replaced atomically, read by the
// server's job manager) and SIGTERM/SIGINT as a request to stop cleanly (checkpoint, then exit kExitCancelled).
#pragma once

#include <atomic>
#include <nlohmann/json.hpp>
#include <string>

namespace voxeld::cli {

constexpr int kExitCancelled = 3;  // the job manager reads this exit code as "stopped on request"

// Writes progress to path (nothing when path is empty); a failed write is reported once, never fatal.
void write_progress(const std::string& path, const nlohmann::json& progress);

// After install_stop_handler(), SIGTERM and SIGINT set this flag instead of killing the process.
void install_stop_handler();
const std::atomic<bool>& stop_requested();

}  // namespace voxeld::cli
