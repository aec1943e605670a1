// Hostile checkpoints made from real ones: a committed checkpoint's records read out, one changed (a size its
// pickle declares, a name it references, a record that inflates to more than it should), and the archive written
// again as a valid ZIP with correct CRC-32s, so only what was changed is wrong.
#pragma once

#include <zlib.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "common/text.h"
#include "io/zip_archive.h"

namespace voxeld::testing {

struct CraftedRecord {
  std::string name;
  std::string bytes;
  bool deflate = false;  // written deflated (method 8), else stored
};

inline std::vector<CraftedRecord> read_records(const std::string& path) {
  std::string file;
  std::vector<CraftedRecord> out;
  for (const ZipRecord& r : verify_zip_archive(path, &file)) {
    std::string storage;
    out.push_back({r.name, std::string(zip_record_bytes(file, r, storage)), false});
  }
  return out;
}

inline void put16(std::string& s, uint32_t v) {
  s += static_cast<char>(v & 0xFF);
  s += static_cast<char>((v >> 8) & 0xFF);
}
inline void put32(std::string& s, uint32_t v) {
  put16(s, v & 0xFFFF);
  put16(s, v >> 16);
}

inline std::string deflate_raw(const std::string& in) {
  z_stream z{};
  if (deflateInit2(&z, 9, Z_DEFLATED, -MAX_WBITS, 8, Z_DEFAULT_STRATEGY) != Z_OK) throw std::runtime_error("deflate");
  std::string out(deflateBound(&z, static_cast<uLong>(in.size())), '\0');
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(in.data()));
  z.avail_in = static_cast<uInt>(in.size());
  z.next_out = reinterpret_cast<Bytef*>(out.data());
  z.avail_out = static_cast<uInt>(out.size());
  deflate(&z, Z_FINISH);
  out.resize(z.total_out);
  deflateEnd(&z);
  return out;
}

// A ZIP of the records, each with a local header, a central directory entry and the end record.
inline void write_zip(const std::string& path, const std::vector<CraftedRecord>& records) {
  std::string out, directory;
  for (const CraftedRecord& r : records) {
    const uint32_t crc = static_cast<uint32_t>(
        crc32(crc32(0L, Z_NULL, 0), reinterpret_cast<const Bytef*>(r.bytes.data()), static_cast<uInt>(r.bytes.size())));
    const std::string data = r.deflate ? deflate_raw(r.bytes) : r.bytes;
    const uint32_t offset = static_cast<uint32_t>(out.size());
    std::string fields;  // version needed, flags, method, time, date, CRC, sizes, name length, extra length
    put16(fields, 20), put16(fields, 0), put16(fields, r.deflate ? 8 : 0), put16(fields, 0), put16(fields, 0);
    put32(fields, crc), put32(fields, static_cast<uint32_t>(data.size())),
        put32(fields, static_cast<uint32_t>(r.bytes.size()));
    put16(fields, static_cast<uint32_t>(r.name.size())), put16(fields, 0);
    put32(out, 0x04034b50);
    out += fields + r.name + data;
    put32(directory, 0x02014b50);
    put16(directory, 20);
    directory += fields;
    put16(directory, 0), put16(directory, 0), put16(directory, 0), put32(directory, 0), put32(directory, offset);
    directory += r.name;
  }
  const uint32_t directory_at = static_cast<uint32_t>(out.size());
  out += directory;
  put32(out, 0x06054b50);
  put16(out, 0), put16(out, 0), put16(out, static_cast<uint32_t>(records.size())),
      put16(out, static_cast<uint32_t>(records.size()));
  put32(out, static_cast<uint32_t>(directory.size())), put32(out, directory_at), put16(out, 0);
  text::write_file_atomic(path, out);
}

inline CraftedRecord& record_named(std::vector<CraftedRecord>& records, const std::string& suffix) {
  for (CraftedRecord& r : records)
    if (r.name.size() >= suffix.size() && r.name.compare(r.name.size() - suffix.size(), suffix.size(), suffix) == 0)
      return r;
  throw std::runtime_error("no record ending in " + suffix);
}

// A pickle integer as LibTorch writes it: BININT1, BININT2 or BININT.
inline std::string pickle_int(uint32_t v) {
  std::string s;
  if (v < 256) return std::string("K") + static_cast<char>(v);
  if (v < 65536) {
    s = "M";
    put16(s, v);
    return s;
  }
  s = "J";
  put32(s, v);
  return s;
}

// data.pkl with the `occurrence`-th integer `from` after the attribute name `attribute` made `to` (0: the
// storage's element count in its persistent id, 1: the tensor's first size).
inline std::string with_declared_int(std::string pickle, const std::string& attribute, uint32_t from, uint32_t to,
                                     int occurrence) {
  size_t at = pickle.find(attribute);
  if (at == std::string::npos) throw std::runtime_error("no attribute " + attribute + " in the pickle");
  const std::string old = pickle_int(from);
  for (int k = 0; k <= occurrence; ++k) {
    at = pickle.find(old, at + 1);
    if (at == std::string::npos) throw std::runtime_error("no such integer after " + attribute);
  }
  return pickle.replace(at, old.size(), pickle_int(to));
}

}  // namespace voxeld::testing
