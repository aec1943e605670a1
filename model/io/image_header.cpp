#include "io/image_header.h"

#include <cstdint>
#include <cstring>

#include "common/error.h"

namespace voxeld {

namespace {

uint32_t big_endian(std::string_view b, size_t at, int bytes) {
  uint32_t v = 0;
  for (int i = 0; i < bytes; ++i) v = (v << 8) | static_cast<unsigned char>(b[at + static_cast<size_t>(i)]);
  return v;
}

}  // namespace

ImageSize png_size_from_header(std::string_view b, const std::string& where) {
  static const char kPng[] = "\x89PNG\r\n\x1a\n";
  if (b.size() < 24 || std::memcmp(b.data(), kPng, 8) != 0)
    throw parse_error(where, 0, "", "not a PNG file (bad signature)");
  // The first chunk is IHDR: length 13, then width and height (4 bytes each, big-endian).
  if (b.substr(12, 4) != "IHDR") throw parse_error(where, 0, "IHDR", "the first chunk is not IHDR");
  const uint32_t w = big_endian(b, 16, 4), h = big_endian(b, 20, 4);
  if (w == 0 || h == 0 || w > 0x7fffffffu || h > 0x7fffffffu)
    throw parse_error(where, 0, "IHDR", "a PNG header with an invalid size");
  return {static_cast<int>(w), static_cast<int>(h)};
}

ImageSize image_size_from_header(std::string_view b, const std::string& where) {
  if (b.size() >= 8 && std::memcmp(b.data(), "\x89PNG", 4) == 0) return png_size_from_header(b, where);
  if (b.size() >= 3 && static_cast<unsigned char>(b[0]) == 0xFF && static_cast<unsigned char>(b[1]) == 0xD8) {
    // Markers from the start of image until a start of frame (SOF0-SOF15 but DHT C4, JPG C8 and DAC CC), which
    // holds the height and width; every marker but the standalone ones carries a 2-byte length.
    size_t p = 2;
    while (p + 4 <= b.size()) {
      if (static_cast<unsigned char>(b[p]) != 0xFF) throw parse_error(where, 0, "", "a JPEG with a damaged marker");
      const unsigned marker = static_cast<unsigned char>(b[p + 1]);
      if (marker == 0xFF) {  // fill byte
        ++p;
        continue;
      }
      if (marker == 0xD8 || marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {
        p += 2;
        continue;
      }
      const uint32_t length = big_endian(b, p + 2, 2);
      if (length < 2) throw parse_error(where, 0, "", "a JPEG with a damaged marker length");
      if (marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC) {
        if (p + 9 > b.size()) break;
        const uint32_t h = big_endian(b, p + 5, 2), w = big_endian(b, p + 7, 2);
        if (w == 0 || h == 0) throw parse_error(where, 0, "", "a JPEG header with an invalid size");
        return {static_cast<int>(w), static_cast<int>(h)};
      }
      if (marker == 0xD9 || marker == 0xDA) break;  // end of image, or scan data before any frame header
      p += 2 + length;
    }
    throw parse_error(where, 0, "", "a JPEG without a frame header");
  }
  throw parse_error(where, 0, "", "not a PNG or JPEG image");
}

ImageSize check_image_header(std::string_view bytes, const std::string& where, int max_side) {
  const ImageSize s = image_size_from_header(bytes, where);
  if (s.width > max_side || s.height > max_side) {
    throw Error(Error::Kind::TooLarge, where + ": the image is " + std::to_string(s.width) + " x " +
                                           std::to_string(s.height) + " pixels; at most " + std::to_string(max_side) +
                                           " x " + std::to_string(max_side) + " are decoded");
  }
  return s;
}

}  // namespace voxeld
