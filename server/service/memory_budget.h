// One budget for the memory that requests make the server hold for a while: request bodies as they are read (and
// the clouds parsed from them), decoded camera images, and checkpoints being loaded. Each takes a reservation
// before it allocates and gives it back when done; one past the budget is refused with a 503 and Retry-After, so
// 40 stalled 60 MB uploads or 8 renders of 4096 x 4096 images can no longer take gigabytes. The budget bounds what
// requests hold, not the models served (those are bounded by --max-models).
#pragma once

#include <cstddef>
#include <mutex>
#include <string>

namespace voxeld::service {

class MemoryBudget {
 public:
  explicit MemoryBudget(size_t total_bytes);

  class Reservation {
   public:
    Reservation() = default;
    Reservation(Reservation&& other) noexcept;
    Reservation& operator=(Reservation&& other) noexcept;
    ~Reservation();
    size_t bytes() const { return bytes_; }

   private:
    friend class MemoryBudget;
    Reservation(MemoryBudget* budget, size_t bytes) : budget_(budget), bytes_(bytes) {}
    MemoryBudget* budget_ = nullptr;
    size_t bytes_ = 0;
  };

  // Throws ApiError (503, Retry-After) naming `what` where `bytes` more would pass the total.
  Reservation reserve(size_t bytes, const std::string& what);
  size_t total() const { return total_; }
  size_t in_use() const;

 private:
  void release(size_t bytes);
  const size_t total_;
  mutable std::mutex mutex_;
  size_t in_use_ = 0;
};

// Half of the machine's physical memory (or of a cgroup's memory limit, where one is set and lower).
size_t default_memory_budget();

}  // namespace voxeld::service
