// The framing of a chunked body (RFC 9112 7.1), checked as its bytes pass: chunk-size = 1*16HEXDIG, then chunk
// extensions (';' onwards, no control bytes but HTAB) and CRLF; chunk data of that size and CRLF; a last chunk of
// size 0, trailer lines and an empty line. A proxy and this server must agree on where the body ends, so nothing
// looser is taken: no sign, no bare LF, no size past 16 hex digits, no line past 4 KiB.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

namespace voxeld::http {

class ChunkFraming {
 public:
  // How many of the n bytes at data are well framed body bytes: fewer than n where an error is found (error() says
  // which) or where the body ends (done(); what follows is the next request's).
  size_t accept(const char* data, size_t n);
  bool done() const { return state_ == State::Done; }
  bool failed() const { return !error_.empty(); }
  const std::string& error() const { return error_; }

 private:
  enum class State {
    SizeFirst,
    Size,
    Extension,
    SizeLF,
    Data,
    DataCR,
    DataLF,
    TrailerFirst,
    Trailer,
    TrailerLF,
    EndLF,
    Done
  };
  bool step(unsigned char c);  // false: c is the first byte that breaks the framing (error_ set)
  bool fail(const std::string& why);

  State state_ = State::SizeFirst;
  uint64_t size_ = 0;    // of the chunk being read
  uint64_t left_ = 0;    // of its data
  size_t digits_ = 0;    // of its size
  size_t line_ = 0;      // bytes of the current size or trailer line
  size_t trailers_ = 0;  // bytes of all trailer lines
  std::string error_;
};

}  // namespace voxeld::http
