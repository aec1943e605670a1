#include "io/zip_archive.h"

#include <zlib.h>

#include <algorithm>
#include <cstring>
#include <fstream>

#include "common/error.h"

namespace voxeld {

namespace {

constexpr uint32_t kLocalHeader = 0x04034b50, kCentralHeader = 0x02014b50, kEndOfDirectory = 0x06054b50,
                   kZip64End = 0x06064b50, kZip64Locator = 0x07064b50;

// Little-endian reads bounded by the buffer; out of range reads fail the check.
class Bytes {
 public:
  Bytes(const std::string& path, const std::string& data) : path_(path), data_(data) {}
  uint64_t size() const { return data_.size(); }
  uint16_t u16(uint64_t at) const { return static_cast<uint16_t>(read(at, 2)); }
  uint32_t u32(uint64_t at) const { return static_cast<uint32_t>(read(at, 4)); }
  uint64_t u64(uint64_t at) const { return read(at, 8); }
  const char* at(uint64_t offset, uint64_t length) const {
    if (offset > data_.size() || length > data_.size() - offset) fail("a record reaches past the end of the file");
    return data_.data() + offset;
  }
  [[noreturn]] void fail(const std::string& what) const {
    throw invalid_input(path_ + ": damaged or not a voxeld checkpoint: " + what);
  }

 private:
  uint64_t read(uint64_t at_offset, int bytes) const {
    const char* p = at(at_offset, static_cast<uint64_t>(bytes));
    uint64_t v = 0;
    for (int i = bytes - 1; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(p[i]);
    return v;
  }
  const std::string& path_;
  const std::string& data_;
};

// What the central directory says of a record, which its local header (and data descriptor) must repeat.
struct CentralFields {
  uint16_t needed, flags, method, time, date;
  uint64_t compressed, size;
};

// The CRC-32 covers a record's data only: a byte changed in its local header (a flag, the method, the name's
// length, a size) changes how a reader such as LibTorch's miniz takes the record without failing the CRC. Every
// field of the local header, and of the data descriptor that follows the data when flag bit 3 is set, is checked
// against the directory; the local extra field (LibTorch's alignment padding) must be whole sub-fields.
void check_local_header(const Bytes& b, uint64_t local, const std::string& record, const ZipRecord& r,
                        const CentralFields& c) {
  const uint16_t name_length = b.u16(local + 26), extra_length = b.u16(local + 28);
  if (b.u16(local + 4) != c.needed || b.u16(local + 6) != c.flags || b.u16(local + 8) != c.method ||
      b.u16(local + 10) != c.time || b.u16(local + 12) != c.date)
    b.fail(record + ": its local header disagrees with the central directory (version, flags, method or time)");
  if (name_length != r.name.size() || std::memcmp(b.at(local + 30, name_length), r.name.data(), name_length) != 0)
    b.fail(record + ": its local header names another record");
  const uint64_t extra = local + 30 + name_length;
  uint64_t e = extra;
  while (e + 4 <= extra + extra_length) e += 4 + b.u16(e + 2);
  if (e != extra + extra_length) b.fail(record + ": its local header's extra field is malformed");
  const uint32_t crc = b.u32(local + 14), compressed = b.u32(local + 18), size = b.u32(local + 22);
  const bool zip64 = compressed == 0xFFFFFFFFu && size == 0xFFFFFFFFu;
  const bool descriptor = (c.flags & 0x8) != 0;
  // With a data descriptor the local fields may be zero (the writer did not know them yet).
  const bool zero = descriptor && crc == 0 && compressed == 0 && size == 0;
  if (!zero && !zip64 && (crc != r.crc32 || compressed != c.compressed || size != c.size))
    b.fail(record + ": its local header's CRC-32 or sizes disagree with the central directory");
  if (zip64 && crc != r.crc32) b.fail(record + ": its local header's CRC-32 disagrees with the central directory");
  if (!descriptor) return;
  // The descriptor: an optional signature, the CRC-32, then both sizes in 4 bytes (8 in ZIP64 archives).
  uint64_t d = r.offset + r.size;
  if (b.u32(d) == 0x08074b50) d += 4;
  if (b.u32(d) != r.crc32) b.fail(record + ": its data descriptor's CRC-32 disagrees with the central directory");
  const bool narrow = b.u32(d + 4) == c.compressed && b.u32(d + 8) == c.size;
  const bool wide = d + 20 <= b.size() && b.u64(d + 4) == c.compressed && b.u64(d + 12) == c.size;
  if (!narrow && !wide) b.fail(record + ": its data descriptor's sizes disagree with the central directory");
}

// zlib's crc32 takes at most 4 GiB a call.
uint32_t stored_crc32(const char* bytes, uint64_t size) {
  uLong crc = crc32(0L, Z_NULL, 0);
  for (uint64_t done = 0; done < size;) {
    const uInt n = static_cast<uInt>(std::min<uint64_t>(size - done, 1u << 30));
    crc = crc32(crc, reinterpret_cast<const Bytef*>(bytes + done), n);
    done += n;
  }
  return static_cast<uint32_t>(crc);
}

// A deflated record inflated through a small window (never its whole size at once): its CRC-32, once it has
// unpacked to exactly `size` bytes.
uint32_t inflated_crc32(const Bytes& b, const std::string& record, const char* bytes, uint64_t compressed,
                        uint64_t size) {
  z_stream z{};
  if (inflateInit2(&z, -MAX_WBITS) != Z_OK) b.fail(record + ": cannot start inflating it");
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(bytes));
  z.avail_in = static_cast<uInt>(std::min<uint64_t>(compressed, 0xFFFFFFFFu));
  unsigned char window[65536];
  uLong crc = crc32(0L, Z_NULL, 0);
  int rc = Z_OK;
  while (rc == Z_OK && z.total_out <= size) {
    z.next_out = window;
    z.avail_out = sizeof(window);
    rc = inflate(&z, Z_NO_FLUSH);
    crc = crc32(crc, window, static_cast<uInt>(sizeof(window) - z.avail_out));
    if (rc == Z_BUF_ERROR && z.avail_in == 0) break;
  }
  const uint64_t produced = z.total_out;
  inflateEnd(&z);
  if (rc != Z_STREAM_END || produced != size) b.fail(record + ": its compressed bytes do not inflate to its size");
  return static_cast<uint32_t>(crc);
}

}  // namespace

std::string_view zip_record_bytes(const std::string& file_bytes, const ZipRecord& record, std::string& storage) {
  const std::string_view raw(file_bytes.data() + record.offset, record.size);
  if (!record.deflated) return raw;
  storage.assign(record.unpacked_size, '\0');
  z_stream z{};
  if (inflateInit2(&z, -MAX_WBITS) != Z_OK) throw invalid_input("record '" + record.name + "': cannot inflate it");
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(raw.data()));
  z.avail_in = static_cast<uInt>(raw.size());
  z.next_out = reinterpret_cast<Bytef*>(storage.data());
  z.avail_out = static_cast<uInt>(storage.size());
  const int rc = inflate(&z, Z_FINISH);
  inflateEnd(&z);
  if (rc != Z_STREAM_END) throw invalid_input("record '" + record.name + "': cannot inflate it");
  return storage;
}

std::vector<ZipRecord> verify_zip_archive(const std::string& path, std::string* file_bytes) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw not_found(path + ": cannot open the file");
  std::string data((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const Bytes b(path, data);
  if (b.size() < 22) b.fail("shorter than a ZIP directory");

  // The end-of-directory record: within the last 64 KiB + 22 bytes (its comment is at most 65535 bytes).
  uint64_t end = b.size() - 22;
  const uint64_t lowest = b.size() > 65557 ? b.size() - 65557 : 0;
  while (b.u32(end) != kEndOfDirectory) {
    if (end == lowest) b.fail("no ZIP end-of-directory record (not a LibTorch archive, or cut short)");
    --end;
  }
  uint64_t entries = b.u16(end + 10), directory_size = b.u32(end + 12), directory = b.u32(end + 16);
  if (end >= 20 && b.u32(end - 20) == kZip64Locator) {
    const uint64_t z = b.u64(end - 20 + 8);
    if (b.u32(z) != kZip64End) b.fail("the ZIP64 locator points at no ZIP64 directory record");
    entries = b.u64(z + 32), directory_size = b.u64(z + 40), directory = b.u64(z + 48);
  }
  if (entries == 0) b.fail("the archive holds no records");
  if (directory > b.size() || directory_size > b.size() - directory)
    b.fail("the central directory lies outside the file");
  // Each central-directory entry is at least 46 bytes: a count beyond that is a damaged count.
  if (entries > directory_size / 46) b.fail("the record count does not fit the central directory");

  std::vector<ZipRecord> records;
  records.reserve(static_cast<size_t>(entries));
  uint64_t p = directory;
  for (uint64_t i = 0; i < entries; ++i) {
    if (b.u32(p) != kCentralHeader) b.fail("central directory entry " + std::to_string(i) + " is malformed");
    const uint16_t needed = b.u16(p + 6), flags = b.u16(p + 8), method = b.u16(p + 10);
    const uint16_t time = b.u16(p + 12), date = b.u16(p + 14);
    ZipRecord r;
    r.crc32 = b.u32(p + 16);
    uint64_t compressed = b.u32(p + 20), size = b.u32(p + 24), local = b.u32(p + 42);
    const uint16_t name_length = b.u16(p + 28), extra_length = b.u16(p + 30), comment_length = b.u16(p + 32);
    r.name.assign(b.at(p + 46, name_length), name_length);
    // ZIP64: the 64-bit values of the fields set to 0xFFFFFFFF, in this order, in extra field 0x0001.
    for (uint64_t e = p + 46 + name_length; e + 4 <= p + 46 + name_length + extra_length;) {
      const uint16_t id = b.u16(e), length = b.u16(e + 2);
      if (id == 0x0001) {
        uint64_t q = e + 4;
        if (size == 0xFFFFFFFFu) size = b.u64(q), q += 8;
        if (compressed == 0xFFFFFFFFu) compressed = b.u64(q), q += 8;
        if (local == 0xFFFFFFFFu) local = b.u64(q), q += 8;
      }
      e += 4 + length;
    }
    const std::string record = "record '" + r.name + "'";
    // LibTorch stores tensors and deflates a few small records (its code/ files).
    if (method != 0 && method != 8) b.fail(record + " uses compression method " + std::to_string(method));
    if (method == 0 && compressed != size) b.fail(record + ": its stored and unpacked sizes differ");
    // Deflate expands at most ~1032x; a size past that (or past 1 GiB for a small record) is a damaged size.
    if (method == 8 && (size > compressed * 1032 + 64 || (size > (1u << 30) && size > compressed * 4)))
      b.fail(record + ": its unpacked size does not fit its compressed size");
    if (b.u32(local) != kLocalHeader) b.fail(record + ": no local header where the directory points");
    r.offset = local + 30 + b.u16(local + 26) + b.u16(local + 28);
    r.size = compressed;
    if (r.offset > directory || r.size > directory - r.offset) b.fail(record + " runs into the central directory");
    check_local_header(b, local, record, r, {needed, flags, method, time, date, compressed, size});
    r.unpacked_size = size;
    r.deflated = method == 8;
    const char* bytes = b.at(r.offset, r.size);
    if (r.deflated && size > kMaxInflatedRecordBytes)
      b.fail(record + " unpacks to " + std::to_string(size) + " bytes, over the " +
             std::to_string(kMaxInflatedRecordBytes) + " a compressed record of a checkpoint may hold");
    const uint32_t crc = r.deflated ? inflated_crc32(b, record, bytes, compressed, size) : stored_crc32(bytes, size);
    if (crc != r.crc32) b.fail(record + " does not match its CRC-32: its bytes were changed");
    records.push_back(std::move(r));
    p += 46 + name_length + extra_length + comment_length;
  }
  // No two records share bytes.
  std::vector<const ZipRecord*> by_offset;
  for (const ZipRecord& r : records) by_offset.push_back(&r);
  std::sort(by_offset.begin(), by_offset.end(),
            [](const ZipRecord* x, const ZipRecord* y) { return x->offset < y->offset; });
  for (size_t i = 1; i < by_offset.size(); ++i) {
    if (by_offset[i - 1]->offset + by_offset[i - 1]->size > by_offset[i]->offset)
      b.fail("records '" + by_offset[i - 1]->name + "' and '" + by_offset[i]->name + "' overlap");
  }
  if (file_bytes != nullptr) *file_bytes = std::move(data);
  return records;
}

}  // namespace voxeld
