// Image sizes read from headers before decoding (io/image_header.h): the PNG and JPEG the simulator and KITTI
// write, a decompression bomb's claim refused as TooLarge, anything else a parse error.
#include "io/image_header.h"

#include <gtest/gtest.h>

#include <string>

#include "common/error.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

std::string be32(uint32_t v) {
  return {static_cast<char>(v >> 24), static_cast<char>(v >> 16), static_cast<char>(v >> 8), static_cast<char>(v)};
}
std::string png_header(uint32_t w, uint32_t h) {
  return std::string("\x89PNG\r\n\x1a\n", 8) + be32(13) + "IHDR" + be32(w) + be32(h) + std::string(5, '\0');
}
std::string jpeg_header(uint16_t w, uint16_t h) {
  // SOI, an APP0 segment of 16 bytes, then SOF0: length, precision, height, width.
  std::string b = "\xFF\xD8\xFF\xE0";
  b += std::string{0, 16} + std::string(14, 'j');
  b += "\xFF\xC0";
  b += std::string{0,
                   17,
                   8,
                   static_cast<char>(h >> 8),
                   static_cast<char>(h & 0xFF),
                   static_cast<char>(w >> 8),
                   static_cast<char>(w & 0xFF),
                   3};
  return b;
}

TEST(ImageHeader, PngAndJpegSizesComeFromTheirHeaders) {
  const ImageSize png = image_size_from_header(png_header(1242, 375), "a.png");
  EXPECT_EQ(png.width, 1242);
  EXPECT_EQ(png.height, 375);
  const ImageSize jpeg = image_size_from_header(jpeg_header(1224, 370), "a.jpg");
  EXPECT_EQ(jpeg.width, 1224);
  EXPECT_EQ(jpeg.height, 370);
}

TEST(ImageHeader, AClaimPastTheLimitIsTooLargeBeforeAnyDecoding) {
  try {
    check_image_header(png_header(20000, 20000), "upload 'image'");
    FAIL() << "a 20000 x 20000 PNG was accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.kind(), Error::Kind::TooLarge);
    EXPECT_NE(std::string(e.what()).find("20000 x 20000 pixels; at most 4096 x 4096"), std::string::npos) << e.what();
  }
  EXPECT_NO_THROW(check_image_header(png_header(4096, 4096), "x"));
  EXPECT_THROW(check_image_header(jpeg_header(5000, 100), "x"), Error);
}

TEST(ImageHeader, OtherBytesAreParseErrorsNamingTheSource) {
  EXPECT_VOXELD_ERROR(image_size_from_header("GIF89a", "upload 'image'"), "upload 'image'", "not a PNG or JPEG");
  EXPECT_VOXELD_ERROR(image_size_from_header(png_header(0, 5), "p.png"), "p.png", "invalid size");
  EXPECT_VOXELD_ERROR(image_size_from_header(png_header(5, 5).substr(0, 20), "p.png"), "p.png", "not a PNG file");
  EXPECT_VOXELD_ERROR(image_size_from_header(std::string("\xFF\xD8\xFF\xE0\x00\x10", 6), "j.jpg"), "j.jpg",
                      "without a frame header");
  EXPECT_VOXELD_ERROR(image_size_from_header(std::string("\xFF\xD8\x00", 3), "j.jpg"), "j.jpg");
}

}  // namespace
}  // namespace voxeld
