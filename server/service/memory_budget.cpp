#include "service/memory_budget.h"

#include <unistd.h>

#include <algorithm>
#include <fstream>
#include <utility>

#include "http/api_error.h"

namespace voxeld::service {

MemoryBudget::MemoryBudget(size_t total_bytes) : total_(total_bytes) {}

MemoryBudget::Reservation::Reservation(Reservation&& other) noexcept
    : budget_(std::exchange(other.budget_, nullptr)), bytes_(std::exchange(other.bytes_, 0)) {}

MemoryBudget::Reservation& MemoryBudget::Reservation::operator=(Reservation&& other) noexcept {
  if (this != &other) {
    if (budget_ != nullptr) budget_->release(bytes_);
    budget_ = std::exchange(other.budget_, nullptr);
    bytes_ = std::exchange(other.bytes_, 0);
  }
  return *this;
}

MemoryBudget::Reservation::~Reservation() {
  if (budget_ != nullptr) budget_->release(bytes_);
}

MemoryBudget::Reservation MemoryBudget::reserve(size_t bytes, const std::string& what) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (bytes > total_ - std::min(in_use_, total_)) {
    const auto mib = [](size_t b) { return std::to_string(b >> 20) + " MiB"; };
    throw http::ApiError(http::ErrorType::Unavailable,
                         what + " needs " + mib(bytes) + " of the server's memory budget, of which " + mib(in_use_) +
                             " of " + mib(total_) + " is held by other requests (--memory-budget-mb); try again",
                         2);
  }
  in_use_ += bytes;
  return Reservation(this, bytes);
}

size_t MemoryBudget::in_use() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return in_use_;
}

void MemoryBudget::release(size_t bytes) {
  std::lock_guard<std::mutex> lock(mutex_);
  in_use_ -= std::min(bytes, in_use_);
}

size_t default_memory_budget() {
  size_t physical = static_cast<size_t>(sysconf(_SC_PHYS_PAGES)) * static_cast<size_t>(sysconf(_SC_PAGESIZE));
  // A container's limit (cgroup v2, then v1) where it is lower than the machine's.
  for (const char* file : {"/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"}) {
    std::ifstream in(file);
    unsigned long long limit = 0;
    if (in >> limit && limit > 0) physical = std::min<size_t>(physical, static_cast<size_t>(limit));
  }
  return physical / 2;
}

}  // namespace voxeld::service
