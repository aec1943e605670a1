#include "common/error.h"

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

const char* kind_name(Error::Kind kind) {
  switch (kind) {
    case Error::Kind::InvalidInput: return "invalid_input";
    case Error::Kind::NotFound: return "not_found";
    case Error::Kind::Io: return "io";
    case Error::Kind::Unsupported: return "unsupported";
    case Error::Kind::TooLarge: return "too_large";
    case Error::Kind::Internal: return "internal";
  }
  return "internal";
}

}  // namespace voxeld
