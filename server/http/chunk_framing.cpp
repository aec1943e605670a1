#include "http/chunk_framing.h"

#include <algorithm>
#include <cstdio>

namespace voxeld::http {
namespace {

constexpr size_t kMaxLine = 4096;           // a chunk-size line, extensions included
constexpr size_t kMaxTrailerBytes = 16384;  // all trailer lines together

int hex_value(unsigned char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

std::string shown(unsigned char c) {
  if (c >= 0x20 && c < 0x7f) return std::string("'") + static_cast<char>(c) + "'";
  char hex[8];
  std::snprintf(hex, sizeof(hex), "0x%02x", c);
  return hex;
}

}  // namespace

bool ChunkFraming::fail(const std::string& why) {
  error_ = "malformed chunked body: " + why;
  return false;
}

bool ChunkFraming::step(unsigned char c) {
  switch (state_) {
    case State::SizeFirst:
      if (hex_value(c) < 0) return fail("a chunk size must start with a hex digit, not " + shown(c));
      size_ = static_cast<uint64_t>(hex_value(c));
      digits_ = 1;
      line_ = 1;
      state_ = State::Size;
      return true;
    case State::Size:
    case State::Extension:
      if (++line_ > kMaxLine) return fail("a chunk-size line over " + std::to_string(kMaxLine) + " bytes");
      if (c == '\r') {
        state_ = State::SizeLF;
        return true;
      }
      if (c == '\n') return fail("a chunk-size line must end in CRLF, not a bare LF");
      if (state_ == State::Size && hex_value(c) >= 0) {
        if (++digits_ > 16) return fail("a chunk size of more than 16 hex digits");
        size_ = size_ * 16 + static_cast<uint64_t>(hex_value(c));
        return true;
      }
      if (state_ == State::Size && c != ';' && c != ' ' && c != '\t')
        return fail("a chunk size holds " + shown(c) + " (hex digits, then ';' and extensions)");
      if (c != '\t' && (c < 0x20 || c == 0x7f)) return fail("a chunk extension holds " + shown(c));
      state_ = State::Extension;
      return true;
    case State::SizeLF:
      if (c != '\n') return fail("a chunk-size line must end in CRLF");
      if (size_ == 0) {
        state_ = State::TrailerFirst;
      } else {
        left_ = size_;
        state_ = State::Data;
      }
      return true;
    case State::Data:  // accept() takes data in bulk, never a byte at a time
      return true;
    case State::DataCR:
      if (c != '\r')
        return fail("a chunk's data must be followed by CRLF (its size says " + std::to_string(size_) + " bytes)");
      state_ = State::DataLF;
      return true;
    case State::DataLF:
      if (c != '\n') return fail("a chunk's data must be followed by CRLF");
      state_ = State::SizeFirst;
      return true;
    case State::TrailerFirst:
      if (c == '\r') {
        state_ = State::EndLF;
        return true;
      }
      state_ = State::Trailer;
      [[fallthrough]];
    case State::Trailer:
      if (++trailers_ > kMaxTrailerBytes) return fail("trailers over " + std::to_string(kMaxTrailerBytes) + " bytes");
      if (c == '\r') {
        state_ = State::TrailerLF;
        return true;
      }
      if (c != '\t' && (c < 0x20 || c == 0x7f)) return fail("a trailer holds " + shown(c));
      return true;
    case State::TrailerLF:
      if (c != '\n') return fail("a trailer line must end in CRLF");
      state_ = State::TrailerFirst;
      return true;
    case State::EndLF:
      if (c != '\n') return fail("the chunked body must end in CRLF");
      state_ = State::Done;
      return true;
    case State::Done: return true;
  }
  return true;
}

size_t ChunkFraming::accept(const char* data, size_t n) {
  if (failed()) return 0;
  size_t i = 0;
  while (i < n) {
    if (state_ == State::Done) return i;
    if (state_ == State::Data) {
      const size_t take = static_cast<size_t>(std::min<uint64_t>(left_, n - i));
      left_ -= take;
      i += take;
      if (left_ == 0) state_ = State::DataCR;
      continue;
    }
    if (!step(static_cast<unsigned char>(data[i]))) return i;
    ++i;
  }
  return n;
}

}  // namespace voxeld::http
