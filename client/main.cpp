// voxeld-client: detection, jobs and models of a running `voxeld serve`, from the shell.
// Exit codes: 0 done, 1 a job that ended without success (jobs wait), 2 usage, 3 no connection,
// 4 client-side error (a 4xx answer, an unreadable local file), 5 server-side error (a 5xx answer).
#include <httplib.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>
#include <vector>

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

constexpr int kJobNotSucceeded = 1, kUsage = 2, kConnection = 3, kClientSide = 4, kServerSide = 5;

// Raised with the exit code it maps to; main() prints it once.
struct Failure {
  int code;
  std::string message;
};

struct Connection {
  std::string url = "http://127.0.0.1:8080";
  std::string api_key;
  int timeout_s = 300;
};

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

class Api {
 public:
  explicit Api(const Connection& c) : client_(c.url) {
    if (!client_.is_valid()) throw Failure{kUsage, "--url '" + c.url + "' is not an http://HOST:PORT address"};
    client_.set_connection_timeout(5, 0);
    client_.set_tcp_nodelay(true);
    client_.set_read_timeout(c.timeout_s, 0);
    client_.set_write_timeout(c.timeout_s, 0);
    if (!c.api_key.empty()) client_.set_bearer_token_auth(c.api_key);
    url_ = c.url;
  }

  httplib::Result checked(httplib::Result r, const std::string& what) {
    if (!r) {
      throw Failure{kConnection, what + ": cannot reach " + url_ + " (" + httplib::to_string(r.error()) + ")"};
    }
    if (r->status >= 400) {
      std::string message = r->body;
      try {
        const json body = json::parse(r->body);
        message = body.at("error").at("type").get<std::string>() + ": " + body["error"]["message"].get<std::string>();
      } catch (const std::exception&) {
      }
      throw Failure{r->status >= 500 ? kServerSide : kClientSide,
                    what + ": HTTP " + std::to_string(r->status) + " " + message};
    }
    return r;
  }
  json get_json(const std::string& path) { return json::parse(checked(client_.Get(path), "GET " + path)->body); }
  std::string get_text(const std::string& path) { return checked(client_.Get(path), "GET " + path)->body; }
  json post_json(const std::string& path, const json& body) {
    return json::parse(checked(client_.Post(path, body.dump(), "application/json"), "POST " + path)->body);
  }
  json del(const std::string& path) { return json::parse(checked(client_.Delete(path), "DELETE " + path)->body); }
  httplib::Result post_multipart(const std::string& path, const httplib::MultipartFormDataItems& items) {
    return checked(client_.Post(path, items), "POST " + path);
  }
  // Server-sent events: on_event(name, data) until it returns false or the stream ends.
  void events(const std::string& path, const std::function<bool(const std::string&, const std::string&)>& on_event) {
    std::string buffer;
    bool stop = false;
    auto r = client_.Get(path, [&](const char* data, size_t n) {
      buffer.append(data, n);
      size_t end;
      while ((end = buffer.find("\n\n")) != std::string::npos) {
        const std::string block = buffer.substr(0, end);
        buffer.erase(0, end + 2);
        std::string name = "message", payload;
        size_t start = 0;
        while (start < block.size()) {
          size_t nl = block.find('\n', start);
          if (nl == std::string::npos) nl = block.size();
          const std::string line = block.substr(start, nl - start);
          if (line.rfind("event: ", 0) == 0) name = line.substr(7);
          if (line.rfind("data: ", 0) == 0) payload += line.substr(6);
          start = nl + 1;
        }
        if (!payload.empty() && !on_event(name, payload)) {
          stop = true;
          return false;
        }
      }
      return true;
    });
    if (!stop) checked(std::move(r), "GET " + path);
  }

 private:
  httplib::Client client_;
  std::string url_;
};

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

// Follows a job until it stops; returns 0 when it succeeded.
int wait_job(Api& api, long id, bool quiet) {
  const bool tty = isatty(STDERR_FILENO) != 0;
  json last;
  auto last_print = std::chrono::steady_clock::now() - std::chrono::hours(1);
  api.events("/v1/jobs/" + std::to_string(id) + "/events", [&](const std::string& name, const std::string& data) {
    last = json::parse(data);
    const auto now = std::chrono::steady_clock::now();
    // Not a terminal: a line every 10 s at most, so logs stay readable.
    if (!quiet && (tty || name == "end" || now - last_print > std::chrono::seconds(10))) {
      progress_line(last, tty);
      last_print = now;
    }
    return name != "end";
  });
  if (!quiet && tty) std::fprintf(stderr, "\n");
  const json job = api.get_json("/v1/jobs/" + std::to_string(id));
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

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"voxeld-client: detect, train, evaluate and manage models on a voxeld server"};
  app.require_subcommand(1);
  Connection conn;
  if (const char* url = std::getenv("VOXELD_URL")) conn.url = url;
  app.add_option("--url", conn.url, "Server address (or $VOXELD_URL)")->capture_default_str();
  app.add_option("--api-key", conn.api_key, "Bearer key (or $VOXELD_API_KEY)")->envname("VOXELD_API_KEY");
  app.add_option("--timeout", conn.timeout_s, "Seconds to wait for an answer")->capture_default_str();

  app.add_subcommand("health", "Liveness and readiness of the server");

  struct {
    std::vector<std::string> files;
    std::string calib, image, out_dir, format = "json", view = "bev", classes;
    double score_threshold = -1, nms_iou = -1;
    bool first_stage_only = false;
  } det;
  CLI::App* detect = app.add_subcommand("detect", "Detect objects in KITTI .bin clouds (uploaded)");
  detect->add_option("files", det.files, "KITTI .bin point clouds")->required()->check(CLI::ExistingFile);
  detect->add_option("--calib", det.calib, "KITTI calib file: camera boxes, 2D boxes, alpha")->check(CLI::ExistingFile);
  detect->add_option("--image", det.image, "Camera image for --format png --view camera")->check(CLI::ExistingFile);
  detect->add_option("--format", det.format, "json, kitti (result lines, needs --calib) or png")
      ->check(CLI::IsMember({"json", "kitti", "png"}))
      ->capture_default_str();
  detect->add_option("--view", det.view, "Picture: bev or camera")->check(CLI::IsMember({"bev", "camera"}));
  detect->add_option("--out", det.out_dir, "Write one file a cloud here (STEM.json, STEM.txt or STEM.png)");
  detect->add_option("--score-threshold", det.score_threshold, "Drop detections scoring below this");
  detect->add_option("--nms-iou", det.nms_iou, "Final NMS IoU");
  detect->add_option("--classes", det.classes, "Keep only these classes (comma separated)");
  detect->add_flag("--first-stage-only", det.first_stage_only,
                   "A two-stage model answers with its dense head's (RPN's) own boxes");

  CLI::App* models = app.add_subcommand("models", "Models the server can serve");
  models->require_subcommand(1);
  models->add_subcommand("list", "Checkpoints in the server's model directory");
  models->add_subcommand("current", "The served model");
  std::string load_name, load_path;
  long load_job = 0;
  CLI::App* load = models->add_subcommand("load", "Swap the served model (the old one serves until it is ready)");
  auto* ln = load->add_option("--name", load_name, "A checkpoint in the model directory");
  auto* lp = load->add_option("--path", load_path, "A checkpoint under a data root");
  auto* lj = load->add_option("--job", load_job, "A succeeded train job's checkpoint");
  ln->excludes(lp)->excludes(lj);
  lp->excludes(lj);
  load->require_option(1);

  CLI::App* jobs = app.add_subcommand("jobs", "Training and evaluation jobs");
  jobs->require_subcommand(1);
  struct {
    std::string config = "cpu_default_roi";
    std::vector<std::string> data, val, set, bank;
    std::string init_name, init_path;
    int epochs = 0, batch_size = 0, max_frames = 0;
    long seed = 0, init_job = 0;
    bool wait = false;
  } tr;
  CLI::App* train = jobs->add_subcommand("train", "Start a train job");
  train->add_option("--config", tr.config, "Built-in config name or a config file on the server")
      ->capture_default_str();
  train->add_option("--data", tr.data, "ROOT[:SPLIT] on the server, or synthkitti:FRAMES[:SEED] (repeatable)")
      ->required();
  train->add_option("--val", tr.val, "Validation data, as --data (repeatable)");
  train->add_option("--epochs", tr.epochs, "Epochs (default: the config's)");
  train->add_option("--batch-size", tr.batch_size, "Batch size (default: the config's)");
  train->add_option("--max-frames", tr.max_frames, "Frames a dataset at most");
  train->add_option("--seed", tr.seed, "Random seed");
  train->add_option("--set", tr.set, "Config override key=value (repeatable)");
  train->add_option("--bank", tr.bank,
                    "ROOT[:SPLIT] on the server: labelled real frames whose objects aug_bank_objects pastes "
                    "(repeatable)");
  auto* in = train->add_option("--init-name", tr.init_name, "Fine-tune from a checkpoint in the model directory");
  auto* ip = train->add_option("--init-path", tr.init_path, "Fine-tune from a checkpoint under a data root");
  auto* ij = train->add_option("--init-job", tr.init_job, "Fine-tune from a succeeded train job's checkpoint");
  in->excludes(ip)->excludes(ij);
  ip->excludes(ij);
  train->add_flag("--wait", tr.wait, "Follow the job with a progress bar until it ends");
  struct {
    std::string model_name, model_path, data, classes;
    long model_job = 0;
    bool wait = false, first_stage_only = false;
  } ev;
  CLI::App* eval = jobs->add_subcommand("eval", "Start an eval job (KITTI AP11 / AP40 of a model on a dataset)");
  eval->add_option("--data", ev.data, "ROOT[:SPLIT] on the server (default split val), or synthkitti:FRAMES[:SEED]")
      ->required();
  eval->add_option("--model-name", ev.model_name, "A checkpoint in the model directory (default: the served one)");
  eval->add_option("--model-path", ev.model_path, "A checkpoint under a data root");
  eval->add_option("--model-job", ev.model_job, "A succeeded train job's checkpoint");
  eval->add_option("--classes", ev.classes, "Classes to evaluate (comma separated)");
  eval->add_flag("--first-stage-only", ev.first_stage_only,
                 "Score a two-stage model's dense head (RPN) alone: the second stage's gain");
  eval->add_flag("--wait", ev.wait, "Follow the job with a progress bar until it ends");
  std::string state_filter;
  CLI::App* list = jobs->add_subcommand("list", "All jobs, newest first");
  list->add_option("--state", state_filter, "Only jobs in this state");
  long job_id = 0;
  bool json_out = false, quiet = false;
  CLI::App* show = jobs->add_subcommand("show", "One job in full (JSON)");
  show->add_option("id", job_id, "Job id")->required();
  CLI::App* cancel = jobs->add_subcommand("cancel", "Cancel a job (a running one stops at a checkpoint)");
  cancel->add_option("id", job_id, "Job id")->required();
  CLI::App* resume = jobs->add_subcommand("resume", "Resume an interrupted, failed or cancelled job");
  resume->add_option("id", job_id, "Job id")->required();
  CLI::App* wait = jobs->add_subcommand("wait", "Follow a job until it ends (exit 0 when it succeeded)");
  wait->add_option("id", job_id, "Job id")->required();
  wait->add_flag("--quiet", quiet, "No progress bar");
  CLI::App* logs = jobs->add_subcommand("log", "The job's log");
  logs->add_option("id", job_id, "Job id")->required();
  std::string artifact, artifact_out;
  CLI::App* artifacts = jobs->add_subcommand("artifacts", "List a job's files, or fetch one with --get");
  artifacts->add_option("id", job_id, "Job id")->required();
  artifacts->add_option("--get", artifact, "Artifact name to download");
  artifacts->add_option("--out", artifact_out, "Where to write it (default: its base name)");
  list->add_flag("--json", json_out, "Print JSON");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    return code == 0 ? 0 : kUsage;
  }

  try {
    Api api(conn);
    if (app.got_subcommand("health")) {
      print_json(api.get_json("/health"));
      print_json(api.get_json("/ready"));
      return 0;
    }
    if (detect->parsed()) {
      if (det.format == "kitti" && det.calib.empty()) throw Failure{kUsage, "--format kitti needs --calib"};
      if (det.view == "camera" && (det.calib.empty() || det.image.empty()))
        throw Failure{kUsage, "--view camera needs --calib and --image"};
      std::string query = "?format=" + det.format + "&view=" + det.view;
      if (det.score_threshold >= 0) query += "&score_threshold=" + std::to_string(det.score_threshold);
      if (det.nms_iou >= 0) query += "&nms_iou=" + std::to_string(det.nms_iou);
      if (det.first_stage_only) query += "&first_stage_only=true";
      if (!det.classes.empty()) query += "&classes=" + det.classes;
      json all = json::array();
      for (const std::string& file : det.files) {
        httplib::MultipartFormDataItems items = {
            {"cloud", read_local(file), fs::path(file).filename().string(), "application/octet-stream"}};
        if (!det.calib.empty()) items.push_back({"calib", read_local(det.calib), "calib.txt", "text/plain"});
        if (!det.image.empty()) items.push_back({"image", read_local(det.image), "image.png", "image/png"});
        const auto r = api.post_multipart("/v1/detect" + query, items);
        const std::string stem = fs::path(file).stem().string();
        if (!det.out_dir.empty()) {
          const std::string ext = det.format == "json" ? ".json" : det.format == "kitti" ? ".txt" : ".png";
          write_local(fs::path(det.out_dir) / (stem + ext), r->body);
          std::fprintf(stderr, "%s -> %s\n", file.c_str(), (fs::path(det.out_dir) / (stem + ext)).c_str());
        } else if (det.format == "json") {
          json result = json::parse(r->body);
          result["file"] = file;
          all.push_back(result);
        } else if (det.format == "kitti") {
          std::printf("%s", r->body.c_str());
        } else {
          throw Failure{kUsage, "--format png needs --out DIR"};
        }
      }
      if (det.out_dir.empty() && det.format == "json") print_json(all.size() == 1 ? all[0] : all);
      return 0;
    }
    if (models->parsed()) {
      if (models->got_subcommand("list")) {
        print_json(api.get_json("/v1/models"));
      } else if (models->got_subcommand("current")) {
        print_json(api.get_json("/v1/models/current"));
      } else {
        json body = !load_name.empty()   ? json{{"name", load_name}}
                    : !load_path.empty() ? json{{"path", fs::absolute(load_path).string()}}
                                         : json{{"job", load_job}};
        const json m = api.post_json("/v1/models/load", body);
        std::printf("serving %s (checksum %s, config %s)\n", m.value("path", "").c_str(),
                    m.value("checksum", "").c_str(), m.value("config_name", "").c_str());
      }
      return 0;
    }
    if (train->parsed()) {
      json body = {{"kind", "train"}, {"config", tr.config}, {"data", json::array()}, {"val", json::array()}};
      for (const auto& d : tr.data) body["data"].push_back(dataset(d, "train"));
      for (const auto& d : tr.val) body["val"].push_back(dataset(d, "val"));
      for (const auto& d : tr.bank) body["bank"].push_back(dataset(d, "train"));
      if (!tr.init_name.empty()) body["init"] = {{"name", tr.init_name}};
      if (!tr.init_path.empty()) body["init"] = {{"path", fs::absolute(tr.init_path).string()}};
      if (tr.init_job > 0) body["init"] = {{"job", tr.init_job}};
      if (tr.epochs > 0) body["epochs"] = tr.epochs;
      if (tr.batch_size > 0) body["batch_size"] = tr.batch_size;
      if (tr.max_frames > 0) body["max_frames"] = tr.max_frames;
      body["seed"] = tr.seed;
      for (const std::string& kv : tr.set) {
        const size_t eq = kv.find('=');
        if (eq == std::string::npos) throw Failure{kUsage, "--set needs key=value, got '" + kv + "'"};
        body["set"][kv.substr(0, eq)] = kv.substr(eq + 1);
      }
      const json job = api.post_json("/v1/jobs", body);
      std::printf("job %ld %s\n", job.value("id", 0L), job.value("state", "").c_str());
      return tr.wait ? wait_job(api, job.value("id", 0L), false) : 0;
    }
    if (eval->parsed()) {
      json body = {{"kind", "eval"}, {"data", dataset(ev.data, "val")}};
      if (!ev.model_name.empty()) body["model"] = {{"name", ev.model_name}};
      if (!ev.model_path.empty()) body["model"] = {{"path", fs::absolute(ev.model_path).string()}};
      if (ev.model_job > 0) body["model"] = {{"job", ev.model_job}};
      if (ev.first_stage_only) body["first_stage_only"] = true;
      if (!ev.classes.empty()) {
        body["classes"] = json::array();
        std::stringstream ss(ev.classes);
        for (std::string c; std::getline(ss, c, ',');) body["classes"].push_back(c);
      }
      const json job = api.post_json("/v1/jobs", body);
      std::printf("job %ld %s\n", job.value("id", 0L), job.value("state", "").c_str());
      return ev.wait ? wait_job(api, job.value("id", 0L), false) : 0;
    }
    const std::string job_path = "/v1/jobs/" + std::to_string(job_id);
    if (list->parsed()) {
      const json j = api.get_json("/v1/jobs" + (state_filter.empty() ? "" : "?state=" + state_filter));
      if (json_out)
        print_json(j);
      else
        print_jobs(j["jobs"]);
    } else if (show->parsed()) {
      print_json(api.get_json(job_path));
    } else if (cancel->parsed()) {
      const json j = api.del(job_path);
      std::printf("job %ld %s\n", job_id,
                  j.value("state", "") == "cancelled" ? "cancelled" : "stopping (it checkpoints first)");
    } else if (resume->parsed()) {
      const json j = api.post_json(job_path + "/resume", json::object());
      std::printf("job %ld %s\n", job_id, j.value("state", "").c_str());
    } else if (wait->parsed()) {
      return wait_job(api, job_id, quiet);
    } else if (logs->parsed()) {
      std::printf("%s", api.get_text(job_path + "/log").c_str());
    } else if (artifacts->parsed()) {
      if (artifact.empty()) {
        const json listing = api.get_json(job_path + "/artifacts");  // kept: the loop reads into it
        for (const json& a : listing["artifacts"])
          std::printf("%10ld  %s\n", a.value("bytes", 0L), a.value("name", "").c_str());
      } else {
        const std::string out = artifact_out.empty() ? fs::path(artifact).filename().string() : artifact_out;
        write_local(out, api.get_text(job_path + "/artifacts/" + artifact));
        std::fprintf(stderr, "wrote %s\n", out.c_str());
      }
    }
    return 0;
  } catch (const Failure& f) {
    std::fprintf(stderr, "voxeld-client: %s\n", f.message.c_str());
    return f.code;
  } catch (const json::exception& e) {
    std::fprintf(stderr, "voxeld-client: the server's answer is not the JSON expected: %s\n", e.what());
    return kServerSide;
  }
}
