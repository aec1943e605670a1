// What a checkpoint's pickles declare, checked before LibTorch reads them (io/torch_pickle.h): the committed models
// pass with every tensor found, and the hostile ones of the third probe (issue 45) are refused by name: a tensor
// claiming more elements than its storage, a storage claiming more bytes than its record, a record that inflates
// past its limit, and pairs that name themselves or each other by reference.
#include <gtest/gtest.h>

#include <filesystem>
#include <string>

#include "common/error.h"
#include "io/torch_pickle.h"
#include "support/checkpoint_craft.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

namespace fs = std::filesystem;
using testing::CraftedRecord;

const std::string kZoo = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/";

class TorchPickle : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(kZoo + "cpu_default.ckpt")) GTEST_SKIP() << "no committed model at " << kZoo;
  }
  testing::TempDir dir_;
};

TEST_F(TorchPickle, CommittedModelsDeclareEveryTensorInsideItsRecord) {
  const CheckpointArchive a = verify_checkpoint_archive(kZoo + "cpu_default.ckpt");
  EXPECT_GT(a.tensors.size(), 20u);
  const TensorDeclaration* notes = a.find("voxeld_notes");
  ASSERT_NE(notes, nullptr);
  EXPECT_EQ(notes->item_bytes, 1);
  std::string config;
  ASSERT_TRUE(a.byte_tensor("voxeld_config", &config));
  EXPECT_NE(config.find("rpn_filters"), std::string::npos) << config.substr(0, 200);
  for (const TensorDeclaration& t : a.tensors) EXPECT_FALSE(t.name.empty()) << t.storage_key;
  // The pair names its first model by reference, a single model's file beside it.
  const CheckpointArchive pair = verify_checkpoint_archive(kZoo + "cpu_real_roi_pair.ckpt");
  CheckpointArchive first;
  EXPECT_EQ(fs::path(first_member_file(kZoo + "cpu_real_roi_pair.ckpt", pair, &first)).filename(), "cpu_real_roi.ckpt");
  EXPECT_NE(first.find("voxeld_config"), nullptr);
}

// A rewritten checkpoint with only data.pkl changed, as `name` in the test's directory.
std::string with_pickle(const testing::TempDir& dir, const std::string& name, const std::string& pickle) {
  std::vector<CraftedRecord> records = testing::read_records(kZoo + "cpu_default.ckpt");
  testing::record_named(records, "/data.pkl").bytes = pickle;
  testing::write_zip(dir.file(name), records);
  return dir.file(name);
}

TEST_F(TorchPickle, DeclaredSizesPastTheirRecordsAreRefused) {
  const CheckpointArchive a = verify_checkpoint_archive(kZoo + "cpu_default.ckpt");
  const uint32_t n = static_cast<uint32_t>(a.find("voxeld_notes")->numel());
  std::vector<CraftedRecord> records = testing::read_records(kZoo + "cpu_default.ckpt");
  const std::string pickle = testing::record_named(records, "/data.pkl").bytes;
  // Rewritten unchanged: accepted (what follows fails only for what it changes).
  EXPECT_NO_THROW(verify_checkpoint_archive(with_pickle(dir_, "same.ckpt", pickle)));
  // The tensor's size alone: 200 M elements of a storage of n (the probe's segfault), and n + 4096 (the probe's
  // 4 KB of heap in GET /v1/models).
  EXPECT_VOXELD_ERROR(verify_checkpoint_archive(with_pickle(
                          dir_, "huge.ckpt", testing::with_declared_int(pickle, "voxeld_notes", n, 200000000, 1))),
                      "huge.ckpt", "reaches element 199999999 of storage");
  EXPECT_VOXELD_ERROR(verify_checkpoint_archive(with_pickle(
                          dir_, "over.ckpt", testing::with_declared_int(pickle, "voxeld_notes", n, n + 4096, 1))),
                      "over.ckpt", "reaches element");
  // The storage's count too: then its record is too short for it.
  const std::string both = testing::with_declared_int(
      testing::with_declared_int(pickle, "voxeld_notes", n, 200000000, 1), "voxeld_notes", n, 200000000, 0);
  const std::string holds = "declares 200000000 bytes, its record holds " + std::to_string(n);
  EXPECT_VOXELD_ERROR(verify_checkpoint_archive(with_pickle(dir_, "both.ckpt", both)), "both.ckpt", holds.c_str());
  // Cut short, an opcode LibTorch never writes, and a call it never makes.
  EXPECT_VOXELD_ERROR(verify_checkpoint_archive(with_pickle(dir_, "cut.ckpt", pickle.substr(0, pickle.size() / 2))),
                      "cut.ckpt", "ends before its STOP");
  std::string odd = pickle;
  odd[2] = 'i';  // INST: builds any class by name
  EXPECT_VOXELD_ERROR(verify_checkpoint_archive(with_pickle(dir_, "odd.ckpt", odd)), "odd.ckpt", "opcode 0x69");
  std::string call = pickle;
  const size_t at = call.find("collections\nOrderedDict");
  ASSERT_NE(at, std::string::npos);
  call.replace(at, 23, "posixpath\nOrderedDict");
  EXPECT_VOXELD_ERROR(verify_checkpoint_archive(with_pickle(dir_, "call.ckpt", call)), "call.ckpt",
                      "a call of 'posixpath OrderedDict'");
}

TEST_F(TorchPickle, NestingIsBounded) {
  // 100 marks, then 100,000 empty tuples in tuples: each refused by its limit, never a deep recursion.
  std::string marks = "\x80\x02";
  for (int i = 0; i < 100; ++i) marks += "(";
  EXPECT_VOXELD_ERROR(read_tensor_declarations(marks, "marks", [](const std::string&) { return -1; }), "marks",
                      "MARKs nested past 64 levels");
  std::string tuples = "\x80\x02)";
  for (int i = 0; i < 100000; ++i) tuples += "\x85";
  EXPECT_VOXELD_ERROR(read_tensor_declarations(tuples + ".", "tuples", [](const std::string&) { return -1; }), "tuples",
                      "tuples nested past 64 levels");
}

TEST_F(TorchPickle, ARecordThatInflatesPastItsLimitIsRefusedWithoutInflatingIt) {
  std::vector<CraftedRecord> records = testing::read_records(kZoo + "cpu_default.ckpt");
  CraftedRecord& code = testing::record_named(records, "/code/__torch__.py");
  code.bytes = std::string(kMaxInflatedRecordBytes + 1, ' ');
  code.deflate = true;
  testing::write_zip(dir_.file("bomb.ckpt"), records);
  EXPECT_LT(fs::file_size(dir_.file("bomb.ckpt")), fs::file_size(kZoo + "cpu_default.ckpt") + (1u << 20));
  EXPECT_VOXELD_ERROR(verify_checkpoint_archive(dir_.file("bomb.ckpt")), "bomb.ckpt",
                      "over the 16777216 a compressed record of a checkpoint may hold");
}

// The zoo's pair with its first model's name changed to `first` (17 characters, as cpu_real_roi.ckpt's), as `name`.
void write_pair_naming(const testing::TempDir& dir, const std::string& name, const std::string& first) {
  ASSERT_EQ(first.size(), std::string("cpu_real_roi.ckpt").size());
  const CheckpointArchive pair = verify_checkpoint_archive(kZoo + "cpu_real_roi_pair.ckpt");
  const TensorDeclaration* file = pair.find("member.0.file");
  ASSERT_NE(file, nullptr);
  std::vector<CraftedRecord> records = testing::read_records(kZoo + "cpu_real_roi_pair.ckpt");
  testing::record_named(records, "/data/" + file->storage_key).bytes = first;
  testing::write_zip(dir.file(name), records);
}

TEST_F(TorchPickle, APairNamingItselfOrEachOtherIsRefused) {
  write_pair_naming(dir_, "selfref_pair.ckpt", "selfref_pair.ckpt");
  CheckpointArchive first;
  const std::string self = dir_.file("selfref_pair.ckpt");
  EXPECT_VOXELD_ERROR(first_member_file(self, verify_checkpoint_archive(self), &first), "selfref_pair.ckpt",
                      "is itself an ensemble");
  write_pair_naming(dir_, "pair_a_refer.ckpt", "pair_b_refer.ckpt");
  write_pair_naming(dir_, "pair_b_refer.ckpt", "pair_a_refer.ckpt");
  const std::string a = dir_.file("pair_a_refer.ckpt");
  EXPECT_VOXELD_ERROR(first_member_file(a, verify_checkpoint_archive(a), &first), "pair_b_refer.ckpt",
                      "is itself an ensemble");
  // A name with a slash, and a single model beside it that is not the file the pair was made with.
  write_pair_naming(dir_, "slash.ckpt", "../etc/passwd.ckp");
  EXPECT_VOXELD_ERROR(
      first_member_file(dir_.file("slash.ckpt"), verify_checkpoint_archive(dir_.file("slash.ckpt")), &first),
      "slash.ckpt", "which is missing");
  // The fuzz target's seed: a hand-made pair naming input.ckpt, as the target writes each input.
  fs::copy_file(std::string(VOXELD_SOURCE_DIR) + "/tests/fuzz/seeds/checkpoint/pair_by_reference.ckpt",
                dir_.file("input.ckpt"));
  EXPECT_VOXELD_ERROR(
      first_member_file(dir_.file("input.ckpt"), verify_checkpoint_archive(dir_.file("input.ckpt")), &first),
      "input.ckpt is itself an ensemble");
  fs::copy_file(kZoo + "cpu_default.ckpt", dir_.file("other_model.ckpt"));
  write_pair_naming(dir_, "other.ckpt", "other_model.ckpt_");
  fs::rename(dir_.file("other_model.ckpt"), dir_.file("other_model.ckpt_"));
  EXPECT_VOXELD_ERROR(
      first_member_file(dir_.file("other.ckpt"), verify_checkpoint_archive(dir_.file("other.ckpt")), &first),
      "other.ckpt", "is not the file it was made with");
}

}  // namespace
}  // namespace voxeld
