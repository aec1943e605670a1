// An image's dimensions read from its header, before anything decodes it: a 380 KiB PNG that claims 20,000 x
// 20,000 pixels decodes to 1.1 GiB. PNG (IHDR) and JPEG (the first SOF marker) are read; they are what KITTI and
// the simulator write.
#pragma once

#include <string>
#include <string_view>

namespace voxeld {

// An image's size in pixels.
struct ImageSize {
  int width = 0;
  int height = 0;
};

constexpr int kMaxImageSide = 4096;  // pixels, either side: KITTI's camera images are 1242 x 375

// A PNG's size from its IHDR; throws parse_error naming `where` for bytes that are not a PNG header.
ImageSize png_size_from_header(std::string_view bytes, const std::string& where);
// The header's size; throws parse_error (400) naming `where` for bytes that are neither a PNG nor a JPEG header.
ImageSize image_size_from_header(std::string_view bytes, const std::string& where);
// image_size_from_header, then TooLarge (413) when a side is past max_side.
ImageSize check_image_header(std::string_view bytes, const std::string& where, int max_side = kMaxImageSide);

}  // namespace voxeld
