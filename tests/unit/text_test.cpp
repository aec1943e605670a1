#include "common/text.h"

#include <gtest/gtest.h>

#include <thread>

#include "common/error.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

TEST(Text, SplitsLinesAndTokens) {
  const auto lines = text::split_lines("a b\r\n\n c\td  \n");
  ASSERT_EQ(lines.size(), 3u);
  EXPECT_EQ(lines[0], "a b");
  EXPECT_EQ(lines[1], "");
  const auto tokens = text::split_whitespace(lines[2]);
  ASSERT_EQ(tokens.size(), 2u);
  EXPECT_EQ(tokens[0], "c");
  EXPECT_EQ(tokens[1], "d");
}

TEST(Text, JoinsWithTheSeparatorBetweenItems) {
  EXPECT_EQ(text::join({"Car", "Pedestrian", "Cyclist"}), "Car, Pedestrian, Cyclist");
  EXPECT_EQ(text::join({"one"}), "one");
  EXPECT_EQ(text::join({}), "");
  EXPECT_EQ(text::join({"a", "b"}, "|"), "a|b");
}

TEST(Text, ParsesNumbersStrictly) {
  EXPECT_DOUBLE_EQ(text::parse_double("1.5e-3", "f", 1, "x"), 1.5e-3);
  EXPECT_EQ(text::parse_double("+2.25", "f", 1, "x"), 2.25);
  EXPECT_EQ(text::parse_double("-0.1", "f", 1, "x"), -0.1);
  EXPECT_EQ(text::parse_double("7.215377000000e+02", "f", 1, "x"), 721.5377);
  EXPECT_VOXELD_ERROR(text::parse_double("+-1", "f.txt", 4, "x"), "'+-1' is not a number");
  EXPECT_VOXELD_ERROR(text::parse_double("1e999", "f.txt", 5, "x"), "not a finite number");
  EXPECT_EQ(text::parse_int("-1", "f", 1, "x"), -1);
  EXPECT_VOXELD_ERROR(text::parse_double("1.5abc", "f.txt", 7, "h"), "f.txt:7", "field h", "'1.5abc' is not a number");
  EXPECT_VOXELD_ERROR(text::parse_double("nan", "f.txt", 2, "x"), "f.txt:2", "not a finite number");
  EXPECT_VOXELD_ERROR(text::parse_double("inf", "f.txt", 2, "x"), "not a finite number");
  EXPECT_VOXELD_ERROR(text::parse_int("0.5", "f.txt", 3, "occluded"), "field occluded", "not an integer");
}

TEST(Text, MissingFileIsNotFound) {
  try {
    text::read_file("/nonexistent/voxeld/file.txt");
    FAIL() << "no throw";
  } catch (const Error& e) {
    EXPECT_EQ(e.kind(), Error::Kind::NotFound);
    EXPECT_NE(std::string(e.what()).find("/nonexistent/voxeld/file.txt"), std::string::npos);
  }
}

TEST(Text, AtomicWriteReplacesWholeFile) {
  testing::TempDir dir;
  text::write_file_atomic(dir.file("a.txt"), "first version, long");
  text::write_file_atomic(dir.file("a.txt"), "second");
  EXPECT_EQ(text::read_file(dir.file("a.txt")), "second");
  // Nothing but the file is left beside it.
  int entries = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir.path())) entries += e.path().filename() != "a.txt";
  EXPECT_EQ(entries, 0);
}

// Two threads writing the same file at once (jobs simulating one shared set) each use their own temporary file, so
// the file is always one complete version.
TEST(Text, ConcurrentAtomicWritesLeaveOneCompleteVersion) {
  testing::TempDir dir;
  const std::string a(200000, 'a'), b(100000, 'b');
  std::thread other([&] {
    for (int i = 0; i < 50; ++i) text::write_file_atomic(dir.file("f.bin"), a);
  });
  for (int i = 0; i < 50; ++i) {
    text::write_file_atomic(dir.file("f.bin"), b);
    const std::string now = text::read_file(dir.file("f.bin"));
    EXPECT_TRUE(now == a || now == b) << "a torn file of " << now.size() << " bytes";
  }
  other.join();
}

}  // namespace
}  // namespace voxeld
