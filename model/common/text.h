// Small helpers for the line-oriented text formats of KITTI (labels, calib, split files).
#pragma once

#include <string>
#include <string_view>
#include <vector>

namespace voxeld::text {

// Whole file into memory; throws NotFound / Io naming the file.
std::string read_file(const std::string& path);
// The file's first max_bytes (all of a shorter one); throws as read_file.
std::string read_file_head(const std::string& path, size_t max_bytes);

// Writes to PATH.tmp then renames, so a reader never sees half a file.
void write_file_atomic(const std::string& path, std::string_view content);

std::vector<std::string_view> split_lines(std::string_view content);
// Without its leading and trailing spaces, tabs and carriage returns.
std::string_view trim(std::string_view v);
std::vector<std::string_view> split_whitespace(std::string_view line);
// The items with the separator between them: the lists messages name (classes, models, configs).
std::string join(const std::vector<std::string>& items, std::string_view separator = ", ");

// Parses a whole token as a finite double; throws parse_error(file, line, field) otherwise.
double parse_double(std::string_view token, const std::string& file, int line, const std::string& field);
int parse_int(std::string_view token, const std::string& file, int line, const std::string& field);

}  // namespace voxeld::text
