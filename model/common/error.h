// voxeld's one error type. Everything the library rejects is thrown as voxeld::Error; the server maps its
// Kind to an HTTP status in one place, the CLI prints what() and exits non-zero.
#pragma once

#include <stdexcept>
#include <string>

namespace voxeld {

class Error : public std::runtime_error {
 public:
  enum class Kind {
    InvalidInput,  // malformed file or argument: the caller can fix it
    NotFound,      // a file, frame or resource that does not exist
    Io,            // the OS refused a read or write
    Unsupported,   // a valid request this build cannot serve
    TooLarge,      // input over a size limit (points a cloud claims, ...)
    StorageFull,   // the disk, a quota or a file-size limit refused a write: nothing was stored
    Internal,      // a broken invariant inside voxeld
  };

  Error(Kind kind, const std::string& message) : std::runtime_error(message), kind_(kind) {}
  Kind kind() const { return kind_; }

 private:
  Kind kind_;
};

// "FILE:LINE: field NAME: WHAT" -- the shape of every parse error, so a user can jump to the spot.
// line 0 means the error is about the file as a whole.
Error parse_error(const std::string& file, int line, const std::string& field, const std::string& what);
Error not_found(const std::string& what);
Error invalid_input(const std::string& what);
Error io_error(const std::string& what);
Error storage_full(const std::string& what);
// io_error, or storage_full when errno says the disk, a quota or a file-size limit refused the write.
Error write_error(const std::string& what, int errno_value);

const char* kind_name(Error::Kind kind);

}  // namespace voxeld
