#include "track.h"

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

namespace fs = std::filesystem;

namespace voxeld::client {
namespace {

// Frame numbers from the file names (000042.bin is frame 42), else their order.
std::vector<long> frame_numbers(const std::vector<std::string>& files) {
  std::vector<long> out;
  bool numbered = true;
  for (const std::string& f : files) {
    const std::string stem = fs::path(f).stem().string();
    numbered = numbered && !stem.empty() && stem.find_first_not_of("0123456789") == std::string::npos;
  }
  for (size_t i = 0; i < files.size(); ++i)
    out.push_back(numbered ? std::stol(fs::path(files[i]).stem().string()) : static_cast<long>(i));
  return out;
}

std::vector<std::string> read_poses(const std::string& path, size_t expected) {
  std::vector<std::string> poses;
  std::istringstream in(read_local(path));
  int line_number = 0;
  for (std::string line; std::getline(in, line);) {
    ++line_number;
    std::istringstream fields(line);
    std::vector<double> v;
    for (double x; fields >> x;) v.push_back(x);
    if (v.empty()) continue;
    if (v.size() != 12)
      throw Failure{kUsage, path + ":" + std::to_string(line_number) +
                                ": a pose is 12 numbers (3 x 4, row-major), got " + std::to_string(v.size())};
    std::string joined;
    for (double x : v) joined += (joined.empty() ? "" : ",") + std::to_string(x);
    poses.push_back(joined);
  }
  if (poses.size() != expected)
    throw Failure{kUsage, path + ": " + std::to_string(poses.size()) + " poses for " + std::to_string(expected) +
                              " point clouds (one a cloud, in order)"};
  return poses;
}

// A detection as a KITTI tracking result line (it needs the camera fields a calibration adds).
std::string tracking_line(long frame, const json& d) {
  if (!d.contains("camera_box") || !d["bbox"].is_array() || !d["track_id"].is_number()) return "";
  const json& c = d["camera_box"];
  const json& b = d["bbox"];
  char line[512];
  std::snprintf(line, sizeof(line),
                "%ld %d %s -1 -1 %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f %.4f\n", frame,
                d["track_id"].get<int>(), d.value("label", "").c_str(), d.value("alpha", 0.0), b[0].get<double>(),
                b[1].get<double>(), b[2].get<double>(), b[3].get<double>(), c[0].get<double>(), c[1].get<double>(),
                c[2].get<double>(), c[3].get<double>(), c[4].get<double>(), c[5].get<double>(), c[6].get<double>(),
                d.value("score", 0.0));
  return line;
}

void print_tracked(const std::string& file, const json& answer) {
  const json& detections = answer["detections"];
  std::printf("%s: frame %d of stream %s, %zu detections, %d tracks alive\n", file.c_str(),
              answer["stream"].value("frame", 0), answer["stream"].value("name", "").c_str(), detections.size(),
              answer["stream"].value("tracks", 0));
  if (detections.empty()) return;
  std::printf("  %6s %-10s %5s %8s %8s %7s %7s %5s %4s\n", "TRACK", "CLASS", "SCORE", "X", "Y", "HEADING", "SPEED",
              "HITS", "AGE");
  for (const json& d : detections) {
    const json& b = d["box"];
    const std::string id = d["track_id"].is_number() ? std::to_string(d["track_id"].get<int>()) : "-";
    const double speed =
        d.contains("velocity") ? std::hypot(d["velocity"][0].get<double>(), d["velocity"][1].get<double>()) : 0.0;
    std::printf("  %6s %-10s %5.3f %8.2f %8.2f %7.3f %5.1fm/s %5d %4d%s\n", id.c_str(), d.value("label", "").c_str(),
                d.value("score", 0.0), b[0].get<double>(), b[1].get<double>(), b[6].get<double>(), speed,
                d.value("hits", 0), d.value("age", 0), d.value("confirmed", true) ? "" : "  (unconfirmed)");
  }
}

}  // namespace

CLI::App* add_track_command(CLI::App& app, TrackArgs& a) {
  CLI::App* cmd = app.add_subcommand(
      "track", "Send point clouds as the frames of a tracking stream: detections with track ids and velocities");
  cmd->add_option("files", a.files, "Point clouds in order (.bin, .pcd, .ply)")->required()->check(CLI::ExistingFile);
  cmd->add_option("--stream", a.stream, "The stream's name")->capture_default_str();
  cmd->add_option("--calib", a.calib, "KITTI calib file: camera boxes and 2D boxes (needed by --format kitti)")
      ->check(CLI::ExistingFile);
  cmd->add_option("--poses", a.poses, "KITTI poses file: one 3 x 4 pose (LiDAR to world) a cloud, in order")
      ->check(CLI::ExistingFile);
  cmd->add_option("--frame-rate", a.frame_rate,
                  "Scans a second: frame N (from the file name where it is a number) at N / rate seconds")
      ->capture_default_str();
  cmd->add_option("--ego-motion", a.ego_motion, "none, or icp (the server registers each scan onto the last)")
      ->check(CLI::IsMember({"none", "icp"}));
  cmd->add_option("--association", a.association, "mahalanobis, iou, distance or none")
      ->check(CLI::IsMember({"mahalanobis", "iou", "distance", "none"}));
  cmd->add_option("--max-misses", a.max_misses, "Scans a track may go unmatched");
  cmd->add_option("--min-hits", a.min_hits, "Matches that confirm a track");
  cmd->add_option("--birth-score", a.birth_score, "Least score that starts a track");
  cmd->add_option("--min-score", a.min_score, "Detections scoring less are not tracked");
  cmd->add_option("--score-threshold", a.score_threshold, "The detector's score threshold");
  cmd->add_option("--model", a.model, "A served model's name");
  cmd->add_option("--format", a.format,
                  "table (the default on a terminal), json (otherwise) or kitti (KITTI tracking result lines; "
                  "needs --calib)")
      ->check(CLI::IsMember({"table", "json", "kitti"}));
  cmd->add_option("--out", a.out, "Write the answers here (one STEM.json a cloud, or --format kitti one file)");
  cmd->add_flag("--keep", a.keep, "Leave the stream on the server afterwards (to send more frames later)");
  return cmd;
}

int run_track(Api& api, const TrackArgs& a) {
  std::string format = a.format.empty() ? (isatty(STDOUT_FILENO) ? "table" : "json") : a.format;
  if (format == "kitti" && a.calib.empty()) throw Failure{kUsage, "--format kitti needs --calib"};
  if (!(a.frame_rate > 0)) throw Failure{kUsage, "--frame-rate must be > 0"};
  std::string query = "?format=json";
  const auto add = [&](const std::string& key, const std::string& value) { query += "&" + key + "=" + value; };
  if (!a.ego_motion.empty()) add("ego_motion", a.ego_motion);
  if (!a.association.empty()) add("association", a.association);
  if (a.max_misses >= 0) add("max_misses", std::to_string(a.max_misses));
  if (a.min_hits >= 0) add("min_hits", std::to_string(a.min_hits));
  if (a.birth_score >= 0) add("birth_score", std::to_string(a.birth_score));
  if (a.min_score >= 0) add("min_score", std::to_string(a.min_score));
  if (a.score_threshold >= 0) add("score_threshold", std::to_string(a.score_threshold));
  if (!a.model.empty()) add("model", a.model);
  const std::vector<long> frames = frame_numbers(a.files);
  const std::vector<std::string> poses =
      a.poses.empty() ? std::vector<std::string>{} : read_poses(a.poses, a.files.size());
  json all = json::array();
  std::string kitti;
  for (size_t i = 0; i < a.files.size(); ++i) {
    std::string q = query;
    char timestamp[64];
    std::snprintf(timestamp, sizeof(timestamp), "%.6f", static_cast<double>(frames[i]) / a.frame_rate);
    q += "&timestamp=" + std::string(timestamp);
    if (!poses.empty()) q += "&pose=" + poses[i];
    httplib::MultipartFormDataItems items = {
        {"cloud", read_local(a.files[i]), fs::path(a.files[i]).filename().string(), "application/octet-stream"}};
    if (!a.calib.empty()) items.push_back({"calib", read_local(a.calib), "calib.txt", "text/plain"});
    const auto r = api.post_multipart("/v1/streams/" + a.stream + "/frames" + q, items);
    json answer = json::parse(r->body);
    if (format == "table") {
      print_tracked(a.files[i], answer);
    } else if (format == "kitti") {
      for (const json& d : answer["detections"]) kitti += tracking_line(frames[i], d);
    } else if (!a.out.empty()) {
      write_local(fs::path(a.out) / (fs::path(a.files[i]).stem().string() + ".json"), r->body);
    } else {
      answer["file"] = a.files[i];
      all.push_back(answer);
    }
  }
  if (format == "kitti") {
    if (a.out.empty())
      std::printf("%s", kitti.c_str());
    else
      write_local(a.out, kitti);
  }
  if (format == "json" && a.out.empty()) print_json(all);
  if (!a.keep) api.del("/v1/streams/" + a.stream);
  return 0;
}

CLI::App* add_streams_command(CLI::App& app, StreamsArgs& a) {
  CLI::App* cmd = app.add_subcommand("streams", "The server's tracking streams (alone: the list)");
  cmd->add_option("--show", a.show, "One stream and its live tracks");
  cmd->add_option("--delete", a.remove, "End a stream");
  cmd->add_flag("--json", a.json, "Print the server's JSON (the default when not on a terminal)");
  return cmd;
}

int run_streams(Api& api, const StreamsArgs& a) {
  if (!a.remove.empty()) {
    print_json(api.del("/v1/streams/" + a.remove));
    return 0;
  }
  const bool table = !a.json && isatty(STDOUT_FILENO);
  if (!a.show.empty()) {
    const json s = api.get_json("/v1/streams/" + a.show);
    if (!table) {
      print_json(s);
      return 0;
    }
    std::printf("stream %s: %ld frames, model %s, idle %.0f s\n", s.value("name", "").c_str(), s.value("frames", 0L),
                s.value("model", "").c_str(), s.value("idle_seconds", 0.0));
    std::printf("  %6s %-10s %8s %8s %7s %5s %4s %6s\n", "TRACK", "CLASS", "X", "Y", "SPEED", "HITS", "AGE", "MISSES");
    for (const json& t : s["tracks"]) {
      const double speed = std::hypot(t["velocity"][0].get<double>(), t["velocity"][1].get<double>());
      std::printf("  %6d %-10s %8.2f %8.2f %5.1fm/s %5d %4d %6d\n", t.value("id", 0), t.value("label", "").c_str(),
                  t["box"][0].get<double>(), t["box"][1].get<double>(), speed, t.value("hits", 0), t.value("age", 0),
                  t.value("misses", 0));
    }
    return 0;
  }
  const json list = api.get_json("/v1/streams");
  if (!table) {
    print_json(list);
    return 0;
  }
  std::printf("%-24s %7s %7s %9s %-24s\n", "STREAM", "FRAMES", "TRACKS", "IDLE", "MODEL");
  for (const json& s : list["streams"])
    std::printf("%-24s %7ld %7d %8.0fs %-24s\n", s.value("name", "").c_str(), s.value("frames", 0L),
                s.value("tracks", 0), s.value("idle_seconds", 0.0), s.value("model", "").c_str());
  return 0;
}

}  // namespace voxeld::client
