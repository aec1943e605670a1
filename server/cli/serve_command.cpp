#include <malloc.h>
#include <pthread.h>
#include <signal.h>

#include <cstdio>
#include <thread>

#include "cli/commands.h"
#include "http/server.h"
#include "net/detector.h"

namespace voxeld::cli {

int run_serve(const http::ServeOptions& options) {
  // One malloc arena for every thread, set before any thread starts: a thread's own arena gives its emptied heaps
  // back to the kernel, so the detection worker faulted its tensors' pages in again on many passes.
  mallopt(M_ARENA_MAX, 1);
  // A write past a file-size limit (RLIMIT_FSIZE) fails that write, answered as 507, instead of killing the server.
  signal(SIGXFSZ, SIG_IGN);
  // SIGTERM and SIGINT are taken by one thread, which stops the server: in-flight requests finish first.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  Detector::check_device(options.device);  // a device this build cannot use is an error at start, not a 503 later
  http::Server server(options);
  std::thread waiter([&] {
    int sig = 0;
    sigwait(&signals, &sig);
    std::printf("voxeld: signal %d, draining and stopping\n", sig);
    std::fflush(stdout);
    server.stop();
  });
  try {
    server.run();
  } catch (...) {
    pthread_kill(waiter.native_handle(), SIGTERM);
    waiter.join();
    throw;
  }
  if (waiter.joinable()) {
    pthread_kill(waiter.native_handle(), SIGTERM);  // run() returned on its own: release the waiter
    waiter.join();
  }
  std::printf("voxeld: stopped\n");
  return 0;
}

}  // namespace voxeld::cli
