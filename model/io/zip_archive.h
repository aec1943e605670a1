// Checks of a ZIP archive's structure and contents before anything trusts it. LibTorch's checkpoints are ZIP files
// of records (data.pkl and the tensors' storages stored, its code/ files deflated), and LibTorch does not verify the
// records' CRC-32 when it reads them: one flipped byte in data.pkl once made a load allocate 15 GB.
// verify_zip_archive reads the central directory, checks that every record lies inside the file where its local
// header says, its sizes agreeing (a deflated one inflating to its size), no two overlapping, and compares each
// record's CRC-32 with the directory's.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace voxeld {

struct ZipRecord {
  std::string name;
  uint64_t offset = 0;  // of the record's data in the file
  uint64_t size = 0;    // of the record's data in the file (compressed, where it is)
  uint64_t unpacked_size = 0;
  bool deflated = false;
  uint32_t crc32 = 0;
};

// A deflated record (LibTorch deflates only its small code/ files) may unpack to at most this: a 6 MB file once
// inflated 1 GiB while it was checked, and LibTorch would inflate it again.
constexpr uint64_t kMaxInflatedRecordBytes = 16u << 20;

// The archive's records, each verified; throws invalid_input naming `path` and the first problem found. With
// `file_bytes`, the whole file as it was checked is handed back (so what is read next is what was verified).
std::vector<ZipRecord> verify_zip_archive(const std::string& path, std::string* file_bytes = nullptr);

// One verified record's contents: a view into file_bytes where it is stored, inflated into `storage` otherwise.
std::string_view zip_record_bytes(const std::string& file_bytes, const ZipRecord& record, std::string& storage);

}  // namespace voxeld
