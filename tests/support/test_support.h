// Shared helpers for voxeld's tests: where ../shared is, temporary directories, small file writers.
#pragma once

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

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

struct RunResult {
  int exit_code;       // -1 when the command did not exit normally
  std::string output;  // stdout and stderr together
};

// BINARY ARGS through the shell, as a user types it; env: "NAME=VALUE ..." set for the run.
inline RunResult run_command(const std::string& binary, const std::string& args, const std::string& env = "") {
  const std::string command = (env.empty() ? "" : "env " + env + " ") + binary + " " + args + " 2>&1";
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return {-1, "popen failed"};
  std::string output;
  std::array<char, 4096> buffer{};
  size_t n;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0) output.append(buffer.data(), n);
  const int status = pclose(pipe);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, output};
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

// The p-quantile (0..1) of a sample by nearest rank; 0 for none (the benches' latency figures).
inline double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[static_cast<size_t>(std::min<double>(static_cast<double>(v.size() - 1), p * (v.size() - 1) + 0.5))];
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
