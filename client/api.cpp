#include "api.h"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>

namespace fs = std::filesystem;

namespace voxeld::client {

std::string read_local(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Failure{kClientSide, path + ": cannot read the file"};
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

void write_local(const fs::path& path, const std::string& content) {
  std::error_code ec;
  if (path.has_parent_path()) fs::create_directories(path.parent_path(), ec);
  std::ofstream out(path, std::ios::binary);
  out << content;
  if (!out) throw Failure{kClientSide, path.string() + ": cannot write the file"};
}

void print_json(const json& j) {
  std::printf("%s\n", j.dump(2).c_str());
}

std::string duration(double seconds) {
  const long s = static_cast<long>(seconds + 0.5);
  char out[32];
  if (s >= 3600)
    std::snprintf(out, sizeof(out), "%ldh%02ldm", s / 3600, (s / 60) % 60);
  else
    std::snprintf(out, sizeof(out), "%ldm%02lds", s / 60, s % 60);
  return out;
}

// One line on stderr: [#######-------------]  35%  train epoch 2/5 step 28/80 loss 2.18 ETA 1m37s
void progress_line(const json& job, bool tty) {
  const json& p = job.value("progress", json::object());
  const double fraction = p.value("fraction", 0.0);
  const int width = 24, filled = static_cast<int>(fraction * width + 0.5);
  std::string bar(static_cast<size_t>(filled), '#');
  bar.append(static_cast<size_t>(width - filled), '-');
  std::string detail = job.value("state", "") + " " + p.value("step_name", "");
  if (p.contains("step") && p.contains("steps")) {
    detail += " epoch " + std::to_string(p.value("epoch", 0)) + "/" + std::to_string(p.value("epochs", 0)) + " step " +
              std::to_string(p.value("step", 0L)) + "/" + std::to_string(p.value("steps", 0L));
  }
  if (p.contains("frames_done")) {
    detail += " frame " + std::to_string(p.value("frames_done", 0L)) + "/" + std::to_string(p.value("frames", 0L));
  }
  if (p.contains("loss")) {
    char loss[48];
    std::snprintf(loss, sizeof(loss), " loss %.3f", p["loss"].value("total", 0.0));
    detail += loss;
  }
  if (p.contains("eta_seconds")) detail += " ETA " + duration(p["eta_seconds"].get<double>());
  std::fprintf(stderr, "%s[%s] %3.0f%%  job %ld %s%s", tty ? "\r" : "", bar.c_str(), fraction * 100,
               job.value("id", 0L), detail.c_str(), tty ? "\033[K" : "\n");
  std::fflush(stderr);
}

json follow_job(Api& api, long id, bool quiet) {
  const bool tty = isatty(STDERR_FILENO) != 0;
  auto last_print = std::chrono::steady_clock::now() - std::chrono::hours(1);
  api.events("/v1/jobs/" + std::to_string(id) + "/events", [&](const std::string& name, const std::string& data) {
    const json last = json::parse(data);
    const auto now = std::chrono::steady_clock::now();
    // Not a terminal: a line every 10 s at most, so logs stay readable.
    if (!quiet && (tty || name == "end" || now - last_print > std::chrono::seconds(10))) {
      progress_line(last, tty);
      last_print = now;
    }
    return name != "end";
  });
  if (!quiet && tty) std::fprintf(stderr, "\n");
  return api.get_json("/v1/jobs/" + std::to_string(id));
}

int wait_job(Api& api, long id, bool quiet) {
  const json job = follow_job(api, id, quiet);
  const std::string state = job.value("state", "");
  std::fprintf(stderr, "job %ld %s%s\n", id, state.c_str(),
               job["error"].is_string() ? (": " + job["error"].get<std::string>()).c_str() : "");
  if (job.contains("summary")) print_json(job["summary"]);
  if (job["checkpoint"].is_string()) std::printf("checkpoint: %s\n", job["checkpoint"].get<std::string>().c_str());
  return state == "succeeded" ? 0 : kJobNotSucceeded;
}

// ROOT or ROOT:SPLIT, or synthkitti:FRAMES[:SEED]
json dataset(const std::string& spec, const std::string& default_split) {
  if (spec.rfind("synthkitti:", 0) == 0) {
    const std::string rest = spec.substr(11);
    const size_t colon = rest.find(':');
    try {
      json s = {{"frames", std::stol(rest.substr(0, colon))}};
      if (colon != std::string::npos) s["seed"] = std::stol(rest.substr(colon + 1));
      return {{"synthkitti", s}, {"split", default_split}};
    } catch (const std::exception&) {
      throw Failure{kUsage, "'" + spec + "': write synthkitti:FRAMES[:SEED]"};
    }
  }
  const size_t colon = spec.rfind(':');
  if (colon != std::string::npos && colon > 0 && spec.find('/', colon) == std::string::npos)
    return {{"root", fs::absolute(spec.substr(0, colon)).string()}, {"split", spec.substr(colon + 1)}};
  return {{"root", fs::absolute(spec).string()}, {"split", default_split}};
}

void print_jobs(const json& list) {
  std::printf("%-6s %-6s %-12s %-8s %s\n", "ID", "KIND", "STATE", "DONE", "ERROR");
  for (const json& j : list) {
    const double fraction = j["progress"].value("fraction", 0.0);
    std::printf("%-6ld %-6s %-12s %7.0f%% %s\n", j.value("id", 0L), j.value("kind", "").c_str(),
                j.value("state", "").c_str(), fraction * 100,
                j["error"].is_string() ? j["error"].get<std::string>().c_str() : "");
  }
}

void print_detections_table(const std::string& file, const json& answer) {
  const json& detections = answer["detections"];
  std::printf("%s: %zu detections (%s, %.1f ms)\n", file.c_str(), detections.size(),
              answer.value("model_name", "").c_str(),
              answer.contains("timings_ms") ? answer["timings_ms"].value("total", 0.0) : 0.0);
  if (detections.empty()) return;
  std::printf("  %-10s %5s %8s %8s %7s %6s %6s %6s %7s %7s\n", "CLASS", "SCORE", "X", "Y", "Z", "DX", "DY", "DZ",
              "HEADING", "RANGE");
  for (const json& d : detections) {
    const json& b = d["box"];
    const double range = std::hypot(b[0].get<double>(), b[1].get<double>());
    std::printf("  %-10s %5.3f %8.2f %8.2f %7.2f %6.2f %6.2f %6.2f %7.3f %6.1fm\n", d.value("label", "").c_str(),
                d.value("score", 0.0), b[0].get<double>(), b[1].get<double>(), b[2].get<double>(), b[3].get<double>(),
                b[4].get<double>(), b[5].get<double>(), b[6].get<double>(), range);
  }
}

void print_models_table(const json& listing) {
  std::printf("%-24s %-8s %-18s %-22s %s\n", "SERVED", "DEFAULT", "CHECKSUM", "CONFIG", "CLASSES");
  for (const json& m : listing["models"]) {
    std::string classes;
    for (const json& c : m["classes"]) classes += (classes.empty() ? "" : ",") + c.get<std::string>();
    std::printf("%-24s %-8s %-18s %-22s %s\n", m.value("name", "").c_str(), m.value("default", false) ? "yes" : "",
                m.value("checksum", "").c_str(), m.value("config_name", "").c_str(), classes.c_str());
  }
  if (listing.contains("available") && !listing["available"].empty()) {
    std::printf("\n%-40s %s\n", "AVAILABLE (models load --name)", "BYTES");
    for (const json& a : listing["available"])
      std::printf("%-40s %ld\n", a.value("name", "").c_str(), a.value("bytes", 0L));
  }
}

}  // namespace voxeld::client
