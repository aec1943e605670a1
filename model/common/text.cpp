#include "common/text.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <charconv>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <system_error>

#include "common/error.h"

namespace voxeld::text {

std::string read_file(const std::string& path) {
  // One read into a string of the file's size: no stream buffer grown and copied twice (a copy of every byte was
  // a tenth of `voxeld eval-tracking`). A file that grows or reports no size (procfs) is read on to its end.
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    if (errno == ENOENT) throw not_found(path + ": no such file");
    throw io_error(path + ": cannot open: " + std::generic_category().message(errno));
  }
  struct stat st {};
  if (::fstat(fd, &st) != 0 || S_ISDIR(st.st_mode)) {
    const int error = S_ISDIR(st.st_mode) ? EISDIR : errno;
    ::close(fd);
    throw io_error(path + ": cannot read: " + std::generic_category().message(error));
  }
  std::string content(static_cast<size_t>(st.st_size > 0 ? st.st_size : 0) + 1, '\0');
  size_t used = 0;
  while (true) {
    if (used == content.size()) content.resize(content.size() * 2 + 4096);
    const ssize_t n = ::read(fd, content.data() + used, content.size() - used);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      const int error = errno;
      ::close(fd);
      throw io_error(path + ": read failed: " + std::generic_category().message(error));
    }
    if (n == 0) break;
    used += static_cast<size_t>(n);
  }
  ::close(fd);
  content.resize(used);
  return content;
}

std::string read_file_head(const std::string& path, size_t max_bytes) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    if (errno == ENOENT) throw not_found(path + ": no such file");
    throw io_error(path + ": cannot open: " + std::generic_category().message(errno));
  }
  std::string head(max_bytes, '\0');
  in.read(head.data(), static_cast<std::streamsize>(max_bytes));
  if (in.bad()) throw io_error(path + ": read failed");
  head.resize(static_cast<size_t>(in.gcount()));
  return head;
}

std::string_view trim(std::string_view v) {
  const size_t start = v.find_first_not_of(" \t\r");
  if (start == std::string_view::npos) return {};
  return v.substr(start, v.find_last_not_of(" \t\r") - start + 1);
}

std::string join(const std::vector<std::string>& items, std::string_view separator) {
  std::string out;
  for (const std::string& item : items) {
    if (!out.empty()) out += separator;
    out += item;
  }
  return out;
}

void write_file_atomic(const std::string& path, std::string_view content) {
  // A name of its own per process and call: two writers of the same file (jobs simulating one shared set) must
  // not truncate each other's temporary file; the rename makes either complete version the file.
  static std::atomic<unsigned long> counter{0};
  const std::string tmp = path + ".tmp." + std::to_string(getpid()) + "." + std::to_string(counter++);
  // POSIX calls, so a full disk is reported as such (errno) and its partial file removed.
  const int fd = open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) throw write_error(tmp + ": cannot open for writing", errno);
  const char* p = content.data();
  size_t left = content.size();
  while (left > 0) {
    const ssize_t n = write(fd, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int e = n < 0 ? errno : ENOSPC;
      close(fd);
      std::remove(tmp.c_str());
      throw write_error(tmp + ": write failed", e);
    }
    p += n;
    left -= static_cast<size_t>(n);
  }
  if (close(fd) != 0) {
    const int e = errno;
    std::remove(tmp.c_str());
    throw write_error(tmp + ": write failed", e);
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const int e = errno;
    std::remove(tmp.c_str());
    throw write_error(path + ": rename failed", e);
  }
}

std::vector<std::string_view> split_lines(std::string_view content) {
  std::vector<std::string_view> lines;
  size_t start = 0;
  while (start < content.size()) {
    size_t end = content.find('\n', start);
    if (end == std::string_view::npos) end = content.size();
    std::string_view line = content.substr(start, end - start);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    lines.push_back(line);
    start = end + 1;
  }
  return lines;
}

std::vector<std::string_view> split_whitespace(std::string_view line) {
  std::vector<std::string_view> tokens;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    size_t start = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t') ++i;
    if (i > start) tokens.push_back(line.substr(start, i - start));
  }
  return tokens;
}

double parse_double(std::string_view token, const std::string& file, int line, const std::string& field) {
  // std::from_chars: correctly rounded as strtod is, without its locale and its copy of the token (a KITTI tracking
  // set is 100,000 numbers: strtod was most of `voxeld eval-tracking`'s time). strtod's leading '+' is taken too.
  std::string_view digits = token;
  if (digits.size() > 1 && digits.front() == '+' && digits[1] != '-' && digits[1] != '+') digits.remove_prefix(1);
  double value = 0;
  const auto [end, error] = std::from_chars(digits.data(), digits.data() + digits.size(), value);
  if (token.empty() || end != digits.data() + digits.size() ||
      (error != std::errc() && error != std::errc::result_out_of_range)) {
    throw parse_error(file, line, field, "'" + std::string(token) + "' is not a number");
  }
  if (error == std::errc::result_out_of_range || !std::isfinite(value)) {
    throw parse_error(file, line, field, "'" + std::string(token) + "' is not a finite number");
  }
  return value;
}

int parse_int(std::string_view token, const std::string& file, int line, const std::string& field) {
  const std::string s(token);
  char* end = nullptr;
  errno = 0;
  const long value = std::strtol(s.c_str(), &end, 10);
  if (s.empty() || end != s.c_str() + s.size() || errno == ERANGE || value < -2147483647L || value > 2147483647L) {
    throw parse_error(file, line, field, "'" + s + "' is not an integer");
  }
  return static_cast<int>(value);
}

}  // namespace voxeld::text
