// What a LibTorch archive's pickles declare, checked before LibTorch reads them. LibTorch (1.13) rebuilds each
// tensor with the element count, offset, sizes and strides that data.pkl declares and never compares them with the
// record that holds the bytes: a 5 MB checkpoint whose notes claimed 200 M elements made the server read past its
// buffer and die, and one that claimed 4 KB more than its record answered 4 KB of heap. verify_checkpoint_archive
// runs the pickles on a small machine of its own (the opcodes LibTorch writes, nothing executed) and checks every
// storage against its record and every tensor against its storage, before anything is allocated from them.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <string_view>
#include <vector>

#include "io/zip_archive.h"

namespace voxeld {

// One tensor data.pkl declares.
struct TensorDeclaration {
  std::string name;         // the attribute it is stored under ("voxeld_notes", "param.vfe...")
  std::string storage_key;  // its storage's record: <archive>/data/<key>
  int item_bytes = 0;       // of its element type
  uint64_t storage_numel = 0;
  uint64_t offset = 0;  // into the storage, in elements
  std::vector<int64_t> sizes, strides;
  uint64_t numel() const;
};

// The tensors a pickle declares; `record_bytes(key)` gives the byte length of storage `key`'s record, or -1 where
// there is none. Throws invalid_input naming `what` (a file and record) and the first problem: an opcode or a call
// LibTorch's checkpoints never hold, a storage whose declared size is not its record's, a tensor reaching past
// its storage, nesting past 64 levels, a pickle that does not end.
std::vector<TensorDeclaration> read_tensor_declarations(std::string_view pickle, const std::string& what,
                                                        const std::function<int64_t(const std::string&)>& record_bytes);

// A checkpoint's archive, verified: the ZIP (io/zip_archive.h), then every pickle in it (data.pkl against its
// storages; constants.pkl and the debug pickles, which voxeld's checkpoints leave without tensors, hold none).
struct CheckpointArchive {
  std::string file_bytes;  // the file as it was verified
  std::vector<ZipRecord> records;
  std::string prefix;  // the archive's folder: "<prefix>/data.pkl"
  std::vector<TensorDeclaration> tensors;
  const TensorDeclaration* find(const std::string& name) const;
  // A uint8 tensor's bytes (a name, a config, a fingerprint) read from its record; false where there is no such
  // tensor.
  bool byte_tensor(const std::string& name, std::string* out) const;
};
CheckpointArchive verify_checkpoint_archive(const std::string& path);

// The records by name and CRC-32, FNV-1a 64 in hex: what a pair that names a file by reference checks it by.
std::string record_fingerprint(const std::vector<ZipRecord>& records);

// A pair whose first model is named by reference (member.0.file and member.0.fingerprint): that file beside `path`,
// verified into `first`, once it is found to be a single model's checkpoint (never an ensemble: a file naming
// itself, or two naming each other, once recursed without end) and still the file the pair was made with. ""
// where the archive holds its first model itself. Throws invalid_input naming `path` otherwise.
std::string first_member_file(const std::string& path, const CheckpointArchive& archive, CheckpointArchive* first);

}  // namespace voxeld
