#include "table1.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <map>
#include <optional>
#include <set>
#include <sstream>

namespace fs = std::filesystem;

namespace voxeld::client {

namespace {

// The seed's augmentation (its section IV.B.5): per-object rotation U[-pi/10, pi/10] and translation N(0, 1) m
// (x and y here), global scaling U[0.95, 1.05] and rotation U[-pi/4, pi/4]. No flip and no ground-truth sampling:
// the seed names neither.
const json kSeedAugmentation = {{"aug_object_rotation", "0.3141592653589793"},
                                {"aug_object_translation", "1.0"},
                                {"aug_global_scale", "0.95, 1.05"},
                                {"aug_global_rotation", "0.7853981633974483"}};
const json kNoAugmentation = {{"aug_object_rotation", "0"},
                              {"aug_object_translation", "0"},
                              {"aug_global_scale", "1, 1"},
                              {"aug_global_rotation", "0"}};

struct Row {
  char id;
  std::string title;
  std::string seed_ap;  // the seed's Table I figure (moderate car AP, KITTI val)
  json set;             // config overrides on top of the base config
};

// `middle`: the 3D convolutional middle layers of rows (d)-(f), dense (conv3d, VoxelNet's) or sparse (SECOND's
// sparse and submanifold convolutions at the sites holding points, as the served models; 2.3x faster to train here).
std::vector<Row> table_rows(const std::string& middle) {
  auto with = [](json base, const json& more) {
    for (const auto& [k, v] : more.items()) base[k] = v;
    base["aug_flip"] = "false";
    base["aug_gt_sampling"] = "0";
    base["aug_bank_objects"] = "0";
    return base;
  };
  return {
      {'a', "Hand-crafted BEV baseline", "77.32",
       with({{"vfe", "bev_handcrafted"}, {"middle", "none"}}, kNoAugmentation)},
      {'b', "Single-layer VFE", "81.12", with({{"vfe", "single"}, {"middle", "none"}}, kNoAugmentation)},
      {'c', "Stacked VFE layers", "84.62", with({{"vfe", "stacked"}, {"middle", "none"}}, kNoAugmentation)},
      {'d', "+ 3D convolutional middle layers", "87.45",
       with({{"vfe", "stacked"}, {"middle", middle}}, kNoAugmentation)},
      {'e', "VoxelNet (+ the seed's augmentation)", "89.60",
       with({{"vfe", "stacked"}, {"middle", middle}}, kSeedAugmentation)},
      {'f', "(e) + Voxel RoI pooling (the seed's model)", "-",
       with({{"vfe", "stacked"}, {"middle", middle}, {"roi_head", "true"}, {"roi_mlp", "16"}, {"roi_fc", "128, 128"}},
            kSeedAugmentation)},
  };
}

struct Measured {
  long train_job = 0, synth_job = 0, real_job = 0;
  long seed = 0;
  double train_seconds = 0;
  json epochs = json::array();  // the train job's epoch records (validations with --patience)
  std::string curve_png;        // the learning curve's file name beside the report (with --patience)
  json synth, real;             // eval reports (null when not run)
  std::vector<std::string> commands;
  double first = 0, last = 0;  // the row's first job created, last job finished (Unix seconds)
};

std::string fixed(double v, int digits = 2) {
  if (!std::isfinite(v)) return "-";
  char out[32];
  std::snprintf(out, sizeof(out), "%.*f", digits, v);
  return out;
}

// A moderate Car figure of an eval report: metric 3d | bev | aos, "AP40" | "AP11"; NaN when absent.
double figure(const json& report, const std::string& metric, const std::string& ap) {
  if (!report.is_object()) return NAN;
  // A model with no detection above its score threshold: the devkit evaluates no curve, its AP is 0.
  if (report.contains("strict") && report["strict"].contains("Car")) {
    for (const json& m : report["strict"]["Car"].value("not_evaluated", json::array()))
      if (m == metric) return 0;
  }
  const json* p = &report;
  for (const std::string& key : {std::string("strict"), std::string("Car"), metric, std::string("moderate"), ap}) {
    if (!p->is_object() || !p->contains(key)) return NAN;
    p = &(*p)[key];
  }
  return p->is_number() ? p->get<double>() : NAN;
}

double mean_iou(const json& report) {
  if (!report.is_object() || !report.contains("per_frame_iou")) return NAN;
  const json& m = report["per_frame_iou"]["mean"];
  return m.is_number() ? m.get<double>() : NAN;
}

long moderate_cars(const json& report) {
  if (!report.is_object() || !report.contains("strict") || !report["strict"].contains("Car")) return 0;
  return report["strict"]["Car"]["num_gt"].value("moderate", 0L);
}

// The jobs of a run by step ("row (a) seed 1 train" -> id), kept beside the report so that --resume reuses the
// steps that succeeded when a run was cut short.
class Manifest {
 public:
  Manifest(fs::path path, bool resume) : path_(std::move(path)) {
    if (resume && fs::exists(path_)) {
      try {
        jobs_ = json::parse(read_local(path_.string()));
      } catch (const json::exception&) {
        throw Failure{kClientSide, path_.string() + ": not the JSON a run writes; remove it to start afresh"};
      }
    }
    if (!jobs_.is_object()) jobs_ = json::object();
  }
  std::optional<long> get(const std::string& step) const {
    if (!jobs_.contains(step)) return std::nullopt;
    return jobs_[step].get<long>();
  }
  void put(const std::string& step, long id) {
    jobs_[step] = id;
    write_local(path_, jobs_.dump(1) + "\n");
  }

 private:
  fs::path path_;
  json jobs_;
};

// What the report reads of an eval report: the moderate Car figures, the counts and the per-frame mean IoU.
json trimmed_report(const json& report) {
  if (!report.is_object()) return json();
  json out = json::object();
  if (report.contains("strict") && report["strict"].contains("Car")) {
    const json& car = report["strict"]["Car"];
    json& to = out["strict"]["Car"];
    for (const char* key : {"num_gt", "not_evaluated"})
      if (car.contains(key)) to[key] = car[key];
    for (const char* metric : {"3d", "bev", "aos"}) {
      if (!car.contains(metric) || !car[metric].contains("moderate")) continue;
      for (const char* ap : {"AP40", "AP11"})
        if (car[metric]["moderate"].contains(ap)) to[metric]["moderate"][ap] = car[metric]["moderate"][ap];
    }
  }
  if (report.contains("per_frame_iou") && report["per_frame_iou"].contains("mean"))
    out["per_frame_iou"]["mean"] = report["per_frame_iou"]["mean"];
  return out;
}

// A train job's epoch records without their per-class copies (the curve reads the Car ones).
json trimmed_epochs(const json& epochs) {
  json out = json::array();
  for (const json& e : epochs) {
    json kept = json::object();
    for (const char* key : {"epoch", "samples", "seconds", "car_moderate", "mean_frame_iou", "train_loss", "val_loss"})
      if (e.contains(key)) kept[key] = e[key];
    out.push_back(kept);
  }
  return out;
}

json to_json(const Measured& m) {
  return {{"train_job", m.train_job},
          {"synth_job", m.synth_job},
          {"real_job", m.real_job},
          {"seed", m.seed},
          {"train_seconds", m.train_seconds},
          {"epochs", trimmed_epochs(m.epochs)},
          {"curve_png", m.curve_png},
          {"synth", trimmed_report(m.synth)},
          {"real", trimmed_report(m.real)},
          {"commands", m.commands},
          {"first", m.first},
          {"last", m.last}};
}

Measured measured_from(const json& j) {
  Measured m;
  m.train_job = j.at("train_job").get<long>(), m.synth_job = j.at("synth_job").get<long>();
  m.real_job = j.at("real_job").get<long>(), m.seed = j.at("seed").get<long>();
  m.train_seconds = j.at("train_seconds").get<double>();
  m.epochs = j.at("epochs"), m.curve_png = j.at("curve_png").get<std::string>();
  m.synth = j.at("synth"), m.real = j.at("real");
  m.commands = j.at("commands").get<std::vector<std::string>>();
  m.first = j.value("first", 0.0), m.last = j.value("last", 0.0);
  return m;
}

// Every finished row's measurements, kept beside the report (OUT.rows.json, committed with it) so that a table too
// long for one machine's session is finished on another: --resume takes the rows it holds, made under the same
// protocol, without their jobs, and runs only the others.
class RowStore {
 public:
  RowStore(fs::path path, bool resume, json protocol) : path_(std::move(path)), protocol_(std::move(protocol)) {
    if (!resume || !fs::exists(path_)) return;
    json stored;
    try {
      stored = json::parse(read_local(path_.string()));
    } catch (const json::exception&) {  // not JSON: refused below with the rest that is not a rows file
    }
    if (!stored.is_object() || !stored.contains("rows") || !stored["rows"].is_object() ||
        !stored.contains("protocol") || !stored["protocol"].is_object()) {
      throw Failure{kClientSide, path_.string() + ": not the JSON a run writes; remove it to start afresh"};
    }
    rows_ = stored["rows"];
    for (const auto& [key, value] : protocol_.items()) {
      const json was = stored["protocol"].value(key, json());
      if (was != value) {
        throw Failure{kUsage, path_.string() + ": its rows were measured with " + key + " = " + was.dump() +
                                  ", this run asks " + value.dump() + "; use the same options or another --out"};
      }
    }
  }
  const fs::path& path() const { return path_; }
  std::optional<Measured> get(const std::string& step) const {
    if (!rows_.contains(step)) return std::nullopt;
    try {
      return measured_from(rows_[step]);
    } catch (const json::exception& e) {
      throw Failure{kClientSide, path_.string() + ": row '" + step + "' is incomplete (" + e.what() + ")"};
    }
  }
  void put(const std::string& step, const Measured& m) {
    rows_[step] = to_json(m);
    write_local(path_, json{{"protocol", protocol_}, {"rows", rows_}}.dump(1) + "\n");
  }

 private:
  fs::path path_;
  json protocol_;
  json rows_ = json::object();
};

// When the run's jobs were created and finished (Unix seconds), so a resumed report still gives the run's span.
struct Span {
  double first = INFINITY, last = 0;
  void add(const json& job) {
    if (job["created_at"].is_number()) first = std::min(first, job["created_at"].get<double>());
    if (job["finished_at"].is_number()) last = std::max(last, job["finished_at"].get<double>());
  }
};
Span run_span;

// Submits a job, follows it to its end over SSE; throws Failure unless it succeeded. A step the manifest holds a
// succeeded job for is not run again.
// A step whose job was interrupted, failed or was cancelled is resumed (a train job from its last checkpoint); one
// still queued or running is followed.
json run_job(Api& api, Manifest& manifest, const json& body, const std::string& what) {
  std::optional<long> id;
  if (const auto previous = manifest.get(what)) {
    const json job = api.get_json("/v1/jobs/" + std::to_string(*previous));
    const std::string state = job.value("state", "");
    if (state == "succeeded") {
      std::fprintf(stderr, "%s: job %ld (done before)\n", what.c_str(), *previous);
      run_span.add(job);
      return job;
    }
    if (state == "queued" || state == "running") {
      std::fprintf(stderr, "%s: job %ld (%s, followed)\n", what.c_str(), *previous, state.c_str());
      id = previous;
    } else if (state == "interrupted" || state == "failed" || state == "cancelled") {
      api.post_json("/v1/jobs/" + std::to_string(*previous) + "/resume", json::object());
      std::fprintf(stderr, "%s: job %ld (%s, resumed)\n", what.c_str(), *previous, state.c_str());
      id = previous;
    }
  }
  if (!id) {
    const json accepted = api.post_json("/v1/jobs", body);
    id = accepted.value("id", 0L);
    manifest.put(what, *id);
    std::fprintf(stderr, "%s: job %ld\n", what.c_str(), *id);
  }
  const json job = follow_job(api, *id, false);
  run_span.add(job);
  if (job.value("state", "") != "succeeded") {
    throw Failure{kJobNotSucceeded, what + ": job " + std::to_string(*id) + " " + job.value("state", "") + ": " +
                                        (job["error"].is_string() ? job["error"].get<std::string>() : "")};
  }
  return job;
}

double step_seconds(const json& job, const std::string& name) {
  double s = 0;
  for (const json& step : job.value("steps", json::array())) {
    if (step.value("name", "") == name && step["seconds"].is_number()) s += step["seconds"].get<double>();
  }
  return s;
}

// A committed report names paths relative to the checkout it is run from, never this machine's own.
std::string relative_paths(std::string text) {
  std::error_code ec;
  const fs::path cwd = fs::current_path(ec);
  if (ec) return text;
  for (const auto& [prefix, replacement] :
       {std::pair<std::string, std::string>{cwd.string() + "/", ""}, {cwd.parent_path().string() + "/", "../"}}) {
    if (prefix.size() <= 1) continue;
    for (size_t at = text.find(prefix); at != std::string::npos; at = text.find(prefix, at + replacement.size()))
      text.replace(at, prefix.size(), replacement);
  }
  return text;
}

std::vector<std::string> commands_of(const json& job) {
  std::vector<std::string> out;
  for (const json& step : job.value("steps", json::array())) out.push_back(relative_paths(step.value("command", "")));
  return out;
}

// Downloads the job artifact whose name ends with `suffix` to `path`; false when the job has none.
bool fetch_artifact(Api& api, long job, const std::string& suffix, const fs::path& path) {
  const std::string base = "/v1/jobs/" + std::to_string(job);
  const json listing = api.get_json(base + "/artifacts");
  for (const json& a : listing.value("artifacts", json::array())) {
    const std::string name = a.value("name", "");
    if (name.size() >= suffix.size() && name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0) {
      write_local(path, api.get_text(base + "/artifacts/" + name));
      return true;
    }
  }
  return false;
}

// The state directory a row's jobs ran under, from its train command's `--out STATE/jobs/N/train`. Job ids are
// unique only within one server's state, and a resumed report may hold rows that several servers measured.
std::string state_dir_of(const Measured& m) {
  for (const std::string& command : m.commands) {
    if (command.rfind("voxeld train ", 0) != 0) continue;
    const size_t flag = command.find(" --out ");
    if (flag == std::string::npos) break;
    size_t start = flag + 7, end = command.find(' ', start);
    if (command[start] == '\'') end = command.find('\'', ++start);
    const std::string out = command.substr(start, end == std::string::npos ? std::string::npos : end - start);
    const size_t jobs = out.rfind("/jobs/");
    if (jobs != std::string::npos) return out.substr(0, jobs);
  }
  return "-";
}

std::string set_text(const json& set) {
  std::string out;
  for (const auto& [k, v] : set.items()) out += (out.empty() ? "" : ", ") + k + " = " + v.get<std::string>();
  return out;
}

// Mean and half the spread of the values (the seeds of one row).
std::pair<double, double> mean_spread(const std::vector<double>& v) {
  if (v.empty()) return {NAN, NAN};
  double sum = 0, lo = v[0], hi = v[0];
  for (double x : v) sum += x, lo = std::min(lo, x), hi = std::max(hi, x);
  return {sum / static_cast<double>(v.size()), (hi - lo) / 2};
}

// A row's learning curve as text: "samples: 3D AP40" at each validation, and where it stopped.
std::string curve_text(const json& epochs, int cap) {
  std::string out;
  int last = 0;
  double best = -1;
  int best_epoch = 0;
  for (const json& e : epochs) {
    last = e.value("epoch", 0);
    if (!e.contains("car_moderate")) continue;
    const double ap = e["car_moderate"].value("3d_ap40", 0.0);
    if (ap > best) best = ap, best_epoch = last;
    out += (out.empty() ? "" : ", ") + std::to_string(e.value("samples", 0L)) + ": " + fixed(ap);
  }
  if (out.empty()) return "-";
  return out + " (" + std::to_string(last) + (last < cap ? " epochs, stopped at the plateau" : " epochs, the cap") +
         "; best " + fixed(best) + " at epoch " + std::to_string(best_epoch) + ")";
}

}  // namespace

int reproduce_table1(Api& api, const Table1Options& o) {
  const auto started = std::chrono::steady_clock::now();
  if (o.seeds.empty()) throw Failure{kUsage, "--seeds needs at least one seed"};
  api.get_json("/health");  // reachable, before anything is submitted
  const json existing = api.get_json("/v1/jobs");
  Manifest manifest(fs::path(o.out).replace_extension(".jobs.json"), o.resume);
  if (!existing.value("jobs", json::array()).empty() && !o.allow_existing_jobs && !o.resume) {
    throw Failure{kUsage, "the server already holds " + std::to_string(existing["jobs"].size()) +
                              " jobs; the table is measured from a clean state (a new --state-dir), or pass "
                              "--allow-existing-jobs"};
  }
  RowStore store(fs::path(o.out).replace_extension(".rows.json"), o.resume,
                 {{"config", o.config},
                  {"frames", o.frames},
                  {"data_seed", o.data_seed},
                  {"epochs", o.epochs},
                  {"patience", o.patience},
                  {"min_delta", o.min_delta},
                  {"middle", o.middle},
                  {"real", o.real}});
  const json synth = {{"synthkitti", {{"frames", o.frames}, {"seed", o.data_seed}}}};
  json real_data = json::array();
  for (const std::string& spec : o.real) real_data.push_back(dataset(spec, "val"));

  const std::vector<Row> rows = table_rows(o.middle);
  std::map<char, std::vector<Measured>> measured;
  const fs::path out_path(o.out);
  const fs::path figures = out_path.parent_path();
  const std::string stem = out_path.stem().string();
  for (const Row& row : rows) {
    if (o.rows.find(row.id) == std::string::npos) continue;
    const size_t seeds = o.seed_rows.find(row.id) != std::string::npos ? o.seeds.size() : 1;
    for (size_t k = 0; k < seeds; ++k) {
      Measured m;
      m.seed = o.seeds[k];
      const std::string name = std::string("row (") + row.id + ") seed " + std::to_string(m.seed);
      if (std::optional<Measured> kept = store.get(name)) {
        std::fprintf(stderr, "%s: measured before (%s)\n", name.c_str(), store.path().filename().c_str());
        run_span.first = std::min(run_span.first, kept->first), run_span.last = std::max(run_span.last, kept->last);
        measured[row.id].push_back(*kept);
        continue;
      }
      json train = {{"kind", "train"},
                    {"config", o.config},
                    {"set", row.set},
                    {"data", json::array({json{{"synthkitti", synth["synthkitti"]}, {"split", "train"}}})},
                    {"epochs", o.epochs},
                    {"seed", m.seed},
                    {"checkpoint_minutes", 5}};
      if (o.patience > 0) {
        train["val"] = json::array({json{{"synthkitti", synth["synthkitti"]}, {"split", "val"}}});
        train["val_every"] = 1;
        train["early_stop"] = {{"patience", o.patience}, {"min_delta", o.min_delta}};
      }
      const json trained = run_job(api, manifest, train, name + " train");
      m.first = trained["created_at"].is_number() ? trained["created_at"].get<double>() : 0;
      m.train_job = trained.value("id", 0L);
      m.train_seconds = step_seconds(trained, "train");
      m.commands = commands_of(trained);
      m.epochs = trained.value("epochs", json::array());
      if (o.patience > 0) {
        m.curve_png = stem + "_" + row.id + (k == 0 ? "" : "_" + std::to_string(m.seed)) + "_curve.png";
        fetch_artifact(api, m.train_job, "validation.png", figures / m.curve_png);
      }
      const json model = {{"job", m.train_job}};
      const json synth_eval = run_job(api, manifest,
                                      {{"kind", "eval"},
                                       {"model", model},
                                       {"data", {{"synthkitti", synth["synthkitti"]}, {"split", "val"}}},
                                       {"classes", {"Car"}}},
                                      name + " eval on SynthKITTI val");
      m.synth_job = synth_eval.value("id", 0L);
      m.synth = api.get_json("/v1/jobs/" + std::to_string(m.synth_job)).value("report", json());
      for (const std::string& c : commands_of(synth_eval)) m.commands.push_back(c);
      if (!real_data.empty()) {
        const json real_eval =
            run_job(api, manifest, {{"kind", "eval"}, {"model", model}, {"data", real_data}, {"classes", {"Car"}}},
                    name + " eval on real");
        m.real_job = real_eval.value("id", 0L);
        m.real = api.get_json("/v1/jobs/" + std::to_string(m.real_job)).value("report", json());
        for (const std::string& c : commands_of(real_eval)) m.commands.push_back(c);
      }
      // The seed's Fig. 5-7 in kind for rows (e) and (f): loss curves and the per-frame IoU of the first seed.
      if ((row.id == 'e' || row.id == 'f') && k == 0) {
        fetch_artifact(api, m.train_job, "losses.png", figures / (stem + "_" + row.id + "_losses.png"));
        fetch_artifact(api, m.synth_job, "per_frame_iou.png", figures / (stem + "_" + row.id + "_iou.png"));
      }
      m.last = run_span.last;
      store.put(name, m);
      measured[row.id].push_back(m);
    }
  }

  // The report.
  std::ostringstream md;
  const std::time_t now = std::time(nullptr);
  char date[32];
  std::strftime(date, sizeof(date), "%Y-%m-%d", std::gmtime(&now));
  const Measured* any = measured.empty() ? nullptr : &measured.begin()->second.front();
  md << "# The seed's ablation (Table I), reproduced through the job API\n\n";
  std::set<std::string> states;
  for (const auto& [id, runs] : measured)
    for (const Measured& m : runs) states.insert(state_dir_of(m));
  md << "Measured " << date << " by `voxeld-client reproduce-table1` against ";
  if (states.size() > 1)
    md << states.size() << " `voxeld serve` state directories (each row's is named under Jobs; `--resume` took the "
       << "rows measured before)";
  else if (o.allow_existing_jobs)
    md << "a `voxeld serve` whose state directory already held other jobs";
  else
    md << "a `voxeld serve` started on a clean state directory";
  md << ": every number below comes from the servers' own train and eval jobs (ids and commands at the end). Nothing "
     << "was tuned on these figures; rerun the same command to remeasure.\n\n";
  md << "- Data: SynthKITTI, " << o.frames << " frames of seed " << o.data_seed << " (its `train` split to train, "
     << "its held-out `val` split to score: " << (any ? moderate_cars(any->synth) : 0) << " moderate cars)";
  if (!o.real.empty()) {
    md << "; real KITTI: ";
    for (size_t i = 0; i < o.real.size(); ++i)
      md << (i ? " + " : "") << "`" << fs::path(o.real[i]).lexically_normal().string() << "`";
    md << " scored as one set (" << (any ? moderate_cars(any->real) : 0) << " moderate cars)";
  }
  md << ".\n- Every row: the built-in config `" << o.config << "` (the grid sized for 2 cores) with the row's "
     << "overrides, ";
  if (o.patience > 0) {
    md << "trained to its plateau: validated on SynthKITTI val after every epoch and stopped once its Car moderate "
       << "3D AP40 had not gained " << fixed(o.min_delta) << " points over the last " << o.patience
       << " validations, at most " << o.epochs << " epochs (the one-cycle schedule spans the cap; no stop before "
       << "its learning rate has fallen below a quarter of its peak, at 80% of it)";
  } else {
    md << o.epochs << (o.epochs == 1 ? " epoch" : " epochs");
  }
  md << " at the config's batch size, the same data, training seed " << o.seeds[0];
  if (o.seeds.size() > 1 && !o.seed_rows.empty()) {
    md << " (rows";
    for (char id : o.seed_rows) md << " (" << id << ")";
    md << " also seed";
    for (size_t i = 1; i < o.seeds.size(); ++i) md << " " << o.seeds[i];
    md << ")";
  }
  md << ", no flip and no ground-truth sampling (the seed names neither). Rows (a)-(d) train without augmentation; "
     << "(e) and (f) with the seed's (object rotation U[-pi/10, pi/10], translation N(0, 1) m in x and y, global "
     << "scaling U[0.95, 1.05], global rotation U[-pi/4, pi/4]). The 3D convolutional middle layers of rows (d)-(f) "
     << (o.middle == "sparse" ? "are sparse (SECOND's sparse and submanifold 3D convolutions at the voxels holding "
                                "points, the served models' middle layers)"
                              : "are dense Conv3D (VoxelNet's)")
     << "; with the RoI head, (f) pools from their voxels.\n";
  md << "- Scores: Car, moderate, KITTI's strict IoU (0.7), AP40 and AP11, by the server's eval jobs (`voxeld eval`: "
     << "the official devkit's protocol); mean IoU is the seed's per-frame figure (the best 3D IoU of each moderate "
     << "car, averaged a frame, then over frames; a model with no detection above its score threshold scores AP 0, "
        "which "
     << "the devkit leaves unevaluated). The seed's figures are its Table I (KITTI val, moderate car AP; "
     << "the paper does not say which AP or IoU) and its mean IoU of 0.644 after 15 epochs.\n\n";

  auto cell_pair = [](double ap40, double ap11) { return fixed(ap40) + " / " + fixed(ap11); };
  md << "## SynthKITTI val\n\n| row | description | seed AP | 3D AP40 / AP11 | BEV AP40 / AP11 | AOS AP40 / AP11 | "
        "mean IoU (seed 0.644) | epochs | train time | seed |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | "
        "--- |\n";
  for (const Row& row : rows) {
    for (const Measured& m : measured[row.id]) {
      md << "| (" << row.id << ") | " << row.title << " | " << row.seed_ap << " | "
         << cell_pair(figure(m.synth, "3d", "AP40"), figure(m.synth, "3d", "AP11")) << " | "
         << cell_pair(figure(m.synth, "bev", "AP40"), figure(m.synth, "bev", "AP11")) << " | "
         << cell_pair(figure(m.synth, "aos", "AP40"), figure(m.synth, "aos", "AP11")) << " | "
         << fixed(mean_iou(m.synth), 3) << " | " << (m.epochs.empty() ? o.epochs : static_cast<int>(m.epochs.size()))
         << " | " << duration(m.train_seconds) << " | " << m.seed << " |\n";
    }
  }
  if (o.patience > 0) {
    md << "\n## Learning curves\n\nCar moderate 3D AP40 on SynthKITTI val after each epoch, by training samples "
          "seen (the row's final figure above is its last checkpoint's, scored by the eval job):\n\n";
    for (const Row& row : rows) {
      for (const Measured& m : measured[row.id])
        md << "- (" << row.id << ") seed " << m.seed << ": " << curve_text(m.epochs, o.epochs) << " (" << m.curve_png
           << ")\n";
    }
  }
  if (!o.real.empty()) {
    md << "\n## Real KITTI frames\n\n| row | description | 3D AP40 / AP11 | BEV AP40 / AP11 | AOS AP40 / AP11 | "
          "mean IoU | seed |\n| --- | --- | --- | --- | --- | --- | --- |\n";
    for (const Row& row : rows) {
      for (const Measured& m : measured[row.id]) {
        md << "| (" << row.id << ") | " << row.title << " | "
           << cell_pair(figure(m.real, "3d", "AP40"), figure(m.real, "3d", "AP11")) << " | "
           << cell_pair(figure(m.real, "bev", "AP40"), figure(m.real, "bev", "AP11")) << " | "
           << cell_pair(figure(m.real, "aos", "AP40"), figure(m.real, "aos", "AP11")) << " | "
           << fixed(mean_iou(m.real), 3) << " | " << m.seed << " |\n";
      }
    }
  }

  // Each step of the seed's ordering against the seeds' spread.
  md << "\n## Does the seed's ordering hold?\n\n";
  double noise = 0;
  int noise_rows = 0;
  std::map<char, double> mean_ap, mean_bev;
  for (const Row& row : rows) {
    std::vector<double> ap, bev;
    for (const Measured& m : measured[row.id]) {
      ap.push_back(figure(m.synth, "3d", "AP40"));
      bev.push_back(figure(m.synth, "bev", "AP40"));
    }
    if (ap.empty()) continue;
    const auto [mean, spread] = mean_spread(ap);
    mean_ap[row.id] = mean;
    mean_bev[row.id] = mean_spread(bev).first;
    if (ap.size() > 1) {
      md << "- Row (" << row.id << ") over " << ap.size() << " seeds: 3D AP40 " << fixed(mean) << " +/- "
         << fixed(spread) << " (half the range).\n";
      noise = std::max(noise, spread);
      ++noise_rows;
    }
  }
  // Each row against the one before it among the rows run.
  std::string steps;
  for (const Row& row : rows)
    if (mean_ap.count(row.id)) steps += row.id;
  for (size_t i = 0; i + 1 < steps.size(); ++i) {
    const char from = steps[i], to = steps[i + 1];
    if (!std::isfinite(mean_ap[to]) || !std::isfinite(mean_ap[from])) continue;
    const double d = mean_ap[to] - mean_ap[from], db = mean_bev[to] - mean_bev[from];
    std::string verdict = d > 0 ? "holds" : "does not hold";
    if (noise_rows > 0 && std::fabs(d) <= noise) verdict += ", within the seeds' spread";
    md << "- (" << from << ") -> (" << to << "): 3D AP40 " << (d >= 0 ? "+" : "") << fixed(d) << ", BEV AP40 "
       << (db >= 0 ? "+" : "") << fixed(db) << " on SynthKITTI val: " << verdict << ".\n";
  }

  if (!o.notes.empty()) md << "\n" << read_local(o.notes) << "\n";
  md << "\n## Figures\n\n";
  if (o.patience > 0) {
    for (const Row& row : rows) {
      for (const Measured& m : measured[row.id])
        md << "![row " << row.id << " seed " << m.seed << " learning curve](" << m.curve_png << ")\n";
    }
    md << "\n";
  }
  for (char id : {'e', 'f'}) {
    if (measured[id].empty()) continue;
    md << "Row (" << id << "), seed " << measured[id].front().seed << ": losses (train job "
       << measured[id].front().train_job << ") and the per-frame IoU on SynthKITTI val (eval job "
       << measured[id].front().synth_job << ").\n\n";
    md << "![row " << id << " losses](" << stem << "_" << id << "_losses.png)\n![row " << id << " per-frame IoU]("
       << stem << "_" << id << "_iou.png)\n\n";
  }

  md << "## Jobs\n\n| row | seed | state directory | train job | SynthKITTI eval job | real eval job | overrides |\n"
        "| --- | --- | --- | --- | --- | --- | --- |\n";
  for (const Row& row : rows) {
    for (const Measured& m : measured[row.id]) {
      md << "| (" << row.id << ") | " << m.seed << " | " << state_dir_of(m) << " | " << m.train_job << " | "
         << m.synth_job << " | " << (m.real_job ? std::to_string(m.real_job) : "-") << " | " << set_text(row.set)
         << " |\n";
    }
  }
  md << "\nCommands the server ran (in each job's directory under the state directory; the first row's, the others "
        "differ by their `--set` overrides and `--seed`):\n\n```\n";
  if (any) {
    for (const std::string& c : any->commands) md << c << "\n";
  }
  double training = 0;
  for (const auto& [id, runs] : measured)
    for (const Measured& m : runs) training += m.train_seconds;
  md << "```\n\nTraining time of all rows (their train steps): " << duration(training) << ". Each row's "
     << "measurements are kept in `" << store.path().filename().string()
     << "` beside this report; `--resume` takes the rows it holds, on any server, and runs only the others.\n\n";
  md << "Wall time of the whole run, from its first job's submission to its last job's end: "
     << duration(run_span.last > run_span.first ? run_span.last - run_span.first : 0.0) << " (this command: "
     << duration(std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count()) << ").\n";
  write_local(out_path, md.str());
  std::fprintf(stderr, "wrote %s\n", out_path.c_str());
  return 0;
}

}  // namespace voxeld::client
