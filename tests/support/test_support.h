// Shared helpers for voxeld's tests: where ../shared is, temporary directories, small file writers.
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

namespace voxeld::testing {

inline std::string shared_dir() {
  if (const char* env = std::getenv("VOXELD_SHARED_DIR")) return env;
  return VOXELD_SHARED_DIR;
}

inline std::string kitti_dir() {
  return shared_dir() + "/kitti";
}
inline std::string eval_vectors_dir() {
  return shared_dir() + "/kitti_eval_vectors";
}

inline bool has_kitti() {
  return std::filesystem::is_directory(kitti_dir() + "/training/velodyne");
}

// A fresh directory removed when the test ends.
class TempDir {
 public:
  TempDir() {
    std::string pattern = (std::filesystem::temp_directory_path() / "voxeld-test-XXXXXX").string();
    if (mkdtemp(pattern.data()) == nullptr) throw std::runtime_error("mkdtemp failed");
    path_ = pattern;
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::string& path() const { return path_; }
  std::string file(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

inline void write_text(const std::string& path, const std::string& content) {
  std::ofstream out(path, std::ios::binary);
  out << content;
}

// The whole file ("" when it cannot be read).
inline std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

}  // namespace voxeld::testing

// Skips the test, saying why, when the real KITTI frames are not beside the checkout.
#define VOXELD_REQUIRE_KITTI()                                                            \
  do {                                                                                    \
    if (!::voxeld::testing::has_kitti())                                                  \
      GTEST_SKIP() << "real KITTI frames not found at " << ::voxeld::testing::kitti_dir() \
                   << " (set VOXELD_SHARED_DIR to the folder holding kitti/); skipping";  \
  } while (0)

// Expects `statement` to throw voxeld::Error whose message contains every one of the given fragments.
#define EXPECT_VOXELD_ERROR(statement, ...)                                \
  do {                                                                     \
    try {                                                                  \
      statement;                                                           \
      ADD_FAILURE() << "expected voxeld::Error from " #statement;          \
    } catch (const ::voxeld::Error& e) {                                   \
      for (const char* fragment : {__VA_ARGS__}) {                         \
        EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) \
            << "message '" << e.what() << "' lacks '" << fragment << "'";  \
      }                                                                    \
    }                                                                      \
  } while (0)
