// Checks of a ZIP archive's structure and contents before anything trusts it. LibTorch's checkpoints are ZIP files
// of records (data.pkl and the tensors' storages stored, its code/ files deflated), and LibTorch does not verify the
// records' CRC-32 when it reads them: one flipped byte in data.pkl once made a load allocate 15 GB.
// verify_zip_archive reads the central directory, checks that every record lies inside the file where its local
// header says, its sizes agreeing (a deflated one inflating to its size), no two overlapping, and compares each
// record's CRC-32 with the directory's.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace voxeld {

struct ZipRecord {
  std::string name;
  uint64_t offset = 0;  // of the record's data in the file
  uint64_t size = 0;    // of the record's data in the file (compressed, where it is)
  uint32_t crc32 = 0;
};

// The archive's records, each verified; throws invalid_input naming `path` and the first problem found.
std::vector<ZipRecord> verify_zip_archive(const std::string& path);

}  // namespace voxeld
