#include "service/stream_registry.h"

#include "http/api_error.h"

namespace voxeld::service {

using http::ApiError;
using http::ErrorType;

StreamRegistry::StreamRegistry(size_t max_streams, double idle_seconds)
    : max_streams_(max_streams), idle_seconds_(idle_seconds) {}

void StreamRegistry::drop_idle() {
  const auto now = std::chrono::steady_clock::now();
  for (auto it = streams_.begin(); it != streams_.end();) {
    Stream& s = *it->second;
    // A stream whose frame is being handled is in use, however long ago its last one began.
    std::unique_lock<std::timed_mutex> busy(s.frames, std::try_to_lock);
    const bool idle = busy.owns_lock() && std::chrono::duration<double>(now - s.last_used).count() > idle_seconds_;
    it = idle ? streams_.erase(it) : std::next(it);
  }
}

std::shared_ptr<Stream> StreamRegistry::open(const std::string& name, const StreamOptions& options) {
  std::lock_guard<std::mutex> lock(mutex_);
  drop_idle();
  const auto it = streams_.find(name);
  if (it != streams_.end()) {
    if (!(it->second->options == options))
      throw ApiError(ErrorType::Conflict, "stream '" + name +
                                              "' exists with other tracker options; DELETE /v1/streams/" + name +
                                              " first, or send its own");
    it->second->last_used = std::chrono::steady_clock::now();
    return it->second;
  }
  if (streams_.size() >= max_streams_)
    throw ApiError(ErrorType::Unavailable,
                   std::to_string(max_streams_) +
                       " streams are open, the server's limit (--max-streams); DELETE one or wait for one to idle out",
                   5);
  auto s = std::make_shared<Stream>(name, options);
  s->last_used = std::chrono::steady_clock::now();
  streams_.emplace(name, s);
  return s;
}

std::shared_ptr<Stream> StreamRegistry::find(const std::string& name) {
  std::lock_guard<std::mutex> lock(mutex_);
  drop_idle();
  const auto it = streams_.find(name);
  return it == streams_.end() ? nullptr : it->second;
}

bool StreamRegistry::remove(const std::string& name) {
  std::lock_guard<std::mutex> lock(mutex_);
  return streams_.erase(name) > 0;  // a frame being handled finishes on its own copy
}

size_t StreamRegistry::size() {
  std::lock_guard<std::mutex> lock(mutex_);
  drop_idle();
  return streams_.size();
}

StreamSummary StreamRegistry::summary(Stream& s) {
  StreamSummary out;
  out.name = s.name;
  out.options = s.options;
  out.frames = s.frame_count;
  out.tracks = s.tracker.tracks().size();
  out.idle_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - s.last_used).count();
  out.model = s.model;
  out.state_bytes = s.tracker.state_bytes() + s.previous_held.bytes();
  out.registration_failures = s.registration_failures;
  return out;
}

std::vector<StreamSummary> StreamRegistry::list() {
  std::vector<std::shared_ptr<Stream>> streams;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    drop_idle();
    for (const auto& [name, s] : streams_) streams.push_back(s);
  }
  std::vector<StreamSummary> out;
  for (const auto& s : streams) {
    std::lock_guard<std::timed_mutex> busy(s->frames);  // a consistent view: between frames
    out.push_back(summary(*s));
  }
  return out;
}

}  // namespace voxeld::service
