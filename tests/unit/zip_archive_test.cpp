// The checkpoint archive's check (io/zip_archive.h) covers each record's local header and data descriptor too: the
// CRC-32 covers only the data, so a byte changed in a local header (its version, flags, method, time, name, sizes)
// once loaded without a word. Every byte of the local headers and descriptors of the committed model's first
// records, flipped alone, is refused; the id and contents of LibTorch's alignment padding are the one part no reader
// uses.
#include <gtest/gtest.h>

#include <filesystem>
#include <string>

#include "common/error.h"
#include "common/text.h"
#include "io/zip_archive.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

uint32_t u32(const std::string& b, size_t at) {
  return static_cast<uint32_t>(static_cast<unsigned char>(b[at])) |
         static_cast<uint32_t>(static_cast<unsigned char>(b[at + 1])) << 8 |
         static_cast<uint32_t>(static_cast<unsigned char>(b[at + 2])) << 16 |
         static_cast<uint32_t>(static_cast<unsigned char>(b[at + 3])) << 24;
}
uint16_t u16(const std::string& b, size_t at) {
  return static_cast<uint16_t>(static_cast<unsigned char>(b[at]) | static_cast<unsigned char>(b[at + 1]) << 8);
}

TEST(ZipArchive, EveryByteOfALocalHeaderAndDescriptorIsChecked) {
  const std::string zoo = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt";
  if (!std::filesystem::exists(zoo)) GTEST_SKIP() << "no committed model at " << zoo;
  const std::string bytes = text::read_file(zoo);
  const std::vector<ZipRecord> records = verify_zip_archive(zoo);
  testing::TempDir dir;
  const std::string flipped_path = dir.file("flipped.ckpt");
  int checked = 0;
  for (size_t k = 0; k < 4; ++k) {
    const ZipRecord& r = records[k];
    // The local header sits before the data: 30 bytes, the name, the extra field.
    size_t local = r.offset;
    while (local > 0 && !(u32(bytes, local) == 0x04034b50 &&
                          local + 30 + u16(bytes, local + 26) + u16(bytes, local + 28) == r.offset))
      --local;
    ASSERT_EQ(u32(bytes, local), 0x04034b50u) << r.name;
    std::vector<size_t> positions;
    for (size_t at = local; at < local + 30 + u16(bytes, local + 26); ++at) positions.push_back(at);
    // The extra field's sub-field lengths; their ids and contents are LibTorch's padding, which nothing reads.
    for (size_t e = local + 30 + u16(bytes, local + 26); e + 4 <= r.offset; e += 4 + u16(bytes, e + 2))
      for (size_t at = e + 2; at < e + 4; ++at) positions.push_back(at);
    // The data descriptor after the data (signature, CRC-32, sizes), where flag bit 3 says there is one.
    if (u16(bytes, local + 6) & 0x8)
      for (size_t at = r.offset + r.size; at < r.offset + r.size + 16; ++at) positions.push_back(at);
    for (size_t at : positions) {
      std::string b = bytes;
      b[at] = static_cast<char>(b[at] ^ 0x01);
      text::write_file_atomic(flipped_path, b);
      EXPECT_VOXELD_ERROR(verify_zip_archive(flipped_path), "flipped.ckpt", "damaged or not a voxeld checkpoint");
      ++checked;
    }
  }
  EXPECT_GT(checked, 4 * 60);
}

}  // namespace
}  // namespace voxeld
