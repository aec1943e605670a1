#include "common/error.h"

#include <cerrno>
#include <cstring>

namespace voxeld {

Error parse_error(const std::string& file, int line, const std::string& field, const std::string& what) {
  std::string message = file;
  if (line > 0) message += ":" + std::to_string(line);
  message += ": ";
  if (!field.empty()) message += "field " + field + ": ";
  message += what;
  return Error(Error::Kind::InvalidInput, message);
}

Error not_found(const std::string& what) {
  return Error(Error::Kind::NotFound, what);
}
Error invalid_input(const std::string& what) {
  return Error(Error::Kind::InvalidInput, what);
}
Error io_error(const std::string& what) {
  return Error(Error::Kind::Io, what);
}

Error storage_full(const std::string& what) {
  return Error(Error::Kind::StorageFull, what);
}

Error write_error(const std::string& what, int errno_value) {
  const std::string why = std::strerror(errno_value);
  if (errno_value == ENOSPC || errno_value == EDQUOT || errno_value == EFBIG) return storage_full(what + ": " + why);
  return io_error(what + ": " + why);
}

const char* kind_name(Error::Kind kind) {
  switch (kind) {
    case Error::Kind::InvalidInput: return "invalid_input";
    case Error::Kind::NotFound: return "not_found";
    case Error::Kind::Io: return "io";
    case Error::Kind::Unsupported: return "unsupported";
    case Error::Kind::TooLarge: return "too_large";
    case Error::Kind::StorageFull: return "storage_full";
    case Error::Kind::Internal: return "internal";
  }
  return "internal";
}

}  // namespace voxeld
