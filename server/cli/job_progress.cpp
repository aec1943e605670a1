#include "cli/job_progress.h"

#include <signal.h>

#include <cstdio>

#include "common/error.h"
#include "common/text.h"

namespace voxeld::cli {

namespace {
std::atomic<bool> g_stop{false};
void on_stop_signal(int) {
  g_stop.store(true);
}
}  // namespace

void write_progress(const std::string& path, const nlohmann::json& progress) {
  if (path.empty()) return;
  static bool reported = false;
  try {
    text::write_file_atomic(path, progress.dump() + "\n");
  } catch (const Error& e) {
    if (!reported) std::fprintf(stderr, "warning: cannot write progress: %s\n", e.what());
    reported = true;
  }
}

void install_stop_handler() {
  struct sigaction action {};
  action.sa_handler = on_stop_signal;
  sigemptyset(&action.sa_mask);
  sigaction(SIGTERM, &action, nullptr);
  sigaction(SIGINT, &action, nullptr);
}

const std::atomic<bool>& stop_requested() {
  return g_stop;
}

}  // namespace voxeld::cli
