// What every fuzz target asserts: a parser either returns or throws voxeld::Error, the clean rejection callers
// turn into an HTTP 4xx or exit status 2. Anything else thrown, and any crash, leak or undefined behaviour the
// sanitizers see, is a finding.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "common/error.h"

namespace voxeld::fuzz {

inline std::string_view text_of(const uint8_t* data, size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

template <class Parse>
int accept_or_reject(Parse&& parse) {
  try {
    parse();
  } catch (const Error&) {
  }
  return 0;
}

}  // namespace voxeld::fuzz
