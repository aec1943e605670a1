// A tracking stream's own settings (service/stream_registry.h), set by its first frame: the tracker's options and
// where its ego-motion comes from. Apart from the registry so the request parser (http/requests.cpp, fuzzed
// without the server) can fill one.
#pragma once

#include <string>

#include "track/tracker.h"

namespace voxeld::service {

struct StreamOptions {
  TrackerOptions tracker;
  std::string ego_motion = "none";  // none (or a pose with each frame) | icp

  // The options a client can set (the rest are the tracker's fixed defaults).
  bool operator==(const StreamOptions& o) const {
    const TrackerOptions &a = tracker, &b = o.tracker;
    return ego_motion == o.ego_motion && a.association == b.association && a.max_misses == b.max_misses &&
           a.min_hits == b.min_hits && a.birth_score == b.birth_score && a.min_score == b.min_score &&
           a.max_tracks == b.max_tracks;
  }
};

}  // namespace voxeld::service
