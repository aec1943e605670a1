#include "jobs/job_spec.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <regex>
#include <set>
#include <utility>

#include "common/error.h"
#include "detector/config.h"
#include "http/api_error.h"
#include "io/torch_pickle.h"
#include "kitti/dataset.h"
#include "track/tracker.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace voxeld::jobs {

namespace {

using http::ApiError;
using http::ErrorType;

[[noreturn]] void bad(const std::string& message) {
  throw ApiError(ErrorType::InvalidRequest, message);
}
[[noreturn]] void invalid(const std::string& message) {
  throw ApiError(ErrorType::Unprocessable, message);
}

constexpr size_t kMaxListedDatasets = 64;  // in a job's data, val, bank or negatives: past any real mix
constexpr size_t kMaxListedClasses = 8;    // KITTI's classes

void check_list_size(const json& list, const std::string& field) {
  if (list.size() > kMaxListedDatasets)
    bad(field + " lists " + std::to_string(list.size()) + " datasets; at most " + std::to_string(kMaxListedDatasets));
}

void allow_only(const json& object, const std::string& where, const std::set<std::string>& keys) {
  for (const auto& [key, value] : object.items()) {
    if (!keys.count(key)) bad(where + ": unknown field '" + key + "'");
  }
}

long integer(const json& object, const std::string& key, const std::string& where, long fallback, long lo, long hi) {
  if (!object.contains(key)) return fallback;
  const json& v = object[key];
  if (!v.is_number_integer()) bad(where + "." + key + " must be an integer");
  const long n = v.get<long>();
  if (n < lo || n > hi)
    invalid(where + "." + key + " = " + std::to_string(n) + " is outside [" + std::to_string(lo) + ", " +
            std::to_string(hi) + "]");
  return n;
}

std::string text(const json& object, const std::string& key, const std::string& where, const std::string& fallback) {
  if (!object.contains(key)) return fallback;
  if (!object[key].is_string()) bad(where + "." + key + " must be a string");
  return object[key].get<std::string>();
}

std::string split_name(const json& object, const std::string& where, const std::string& fallback) {
  const std::string split = text(object, "split", where, fallback);
  // A file name (longer ones made the file system's checks throw, found by tests/fuzz/job_request_fuzz.cpp), and
  // never an option: job steps take it as an argument.
  http::check_file_name(split, where + ".split");
  return split;
}

// One dataset entry: a KITTI tree under a data root, or a SynthKITTI set the job generates first.
json normalise_data(const json& d, const std::string& where, const SpecContext& context, const std::string& split) {
  if (!d.is_object()) bad(where + " must be an object: {\"root\": DIR} or {\"synthkitti\": {...}}");
  if (d.contains("synthkitti") == d.contains("root")) bad(where + " needs exactly one of 'root' or 'synthkitti'");
  if (d.contains("synthkitti")) {
    allow_only(d, where, {"synthkitti", "split"});
    const json& s = d["synthkitti"];
    if (!s.is_object()) bad(where + ".synthkitti must be an object {\"frames\", \"seed\"}");
    const std::string sw = where + ".synthkitti";
    allow_only(s, sw, {"frames", "seed", "val_fraction"});
    double val_fraction = 0.2;
    if (s.contains("val_fraction")) {
      if (!s["val_fraction"].is_number()) bad(sw + ".val_fraction must be a number");
      val_fraction = s["val_fraction"].get<double>();
      if (!(val_fraction > 0 && val_fraction < 1)) invalid(sw + ".val_fraction must be in (0, 1)");
    }
    return {{"synthkitti",
             {{"frames", integer(s, "frames", sw, 100, 2, 20000)},
              {"seed", integer(s, "seed", sw, 0, 0, 1L << 40)},
              {"val_fraction", val_fraction}}},
            {"split", split_name(d, where, split)}};
  }
  allow_only(d, where, {"root", "split"});
  const std::string root = text(d, "root", where, "");
  const std::string canonical = context.data_roots->directory(root, where + ".root");
  const std::string split_file = split_name(d, where, split);
  try {
    KittiIndex::open(canonical);
    // An empty ImageSets file would run a job on nothing (and an eval would score every label as missed).
    const fs::path image_set = fs::path(canonical) / "ImageSets" / (split_file + ".txt");
    if (fs::exists(image_set) && read_image_set(image_set.string()).empty())
      invalid(where + ".split: " + image_set.string() + " lists no frames");
  } catch (const Error& e) {
    invalid(where + ".root: " + e.what());
  }
  return {{"root", canonical}, {"split", split_file}};
}

std::string model_checkpoint(const json& m, const SpecContext& context) {
  if (!m.is_object()) bad("model must be an object: {\"name\"}, {\"path\"}, {\"job\"} or {\"served\"}");
  allow_only(m, "model", {"name", "path", "job", "served"});
  if (m.size() != 1) bad("model needs exactly one of 'name', 'path', 'job' or 'served'");
  if (m.contains("served")) {
    if (!context.served_checkpoint) bad("model.served: no models are served here");
    return context.served_checkpoint(text(m, "served", "model", ""));
  }
  if (m.contains("job")) {
    if (!m["job"].is_number_integer()) bad("model.job must be a job id");
    return context.job_checkpoint(m["job"].get<long>());
  }
  if (m.contains("path")) return context.data_roots->file(text(m, "path", "model", ""), "model.path");
  return http::model_dir_file(context.model_dir, text(m, "name", "model", ""));
}

// A checkpoint a job will read, checked at submit (as POST /v1/models/load checks it) rather than when its step
// runs: the archive's directory, local headers and CRC-32s, and the sizes its pickle declares (io/torch_pickle.h).
std::string verified_checkpoint(const json& m, const SpecContext& context, const std::string& where) {
  const std::string path = model_checkpoint(m, context);
  try {
    verify_checkpoint_archive(path);
  } catch (const Error& e) {
    std::string what = e.what();
    // The message names the server's file; the client named the checkpoint, so it is told in those terms.
    if (what.rfind(path, 0) == 0) what = what.substr(path.size());
    invalid(where + ": the checkpoint is not usable" + what);
  }
  return path;
}

json normalise_train(const json& body, const SpecContext& context) {
  allow_only(body, "train job",
             {"kind", "config", "set", "data", "val", "epochs", "batch_size", "seed", "max_frames", "val_every",
              "checkpoint_minutes", "resume_from", "bank", "negatives", "init", "teacher", "workers", "early_stop"});
  json out = {{"kind", "train"}};
  std::string config_name = text(body, "config", "train job", "cpu_default_roi");
  const std::string config_asked = config_name;  // as the request named it, for messages (never a resolved path)
  const auto builtins = builtin_config_names();
  if (std::find(builtins.begin(), builtins.end(), config_name) == builtins.end())
    config_name = context.data_roots->file(config_name, "config");
  std::vector<std::string> overrides;
  json set = json::object();
  if (body.contains("set")) {
    if (!body["set"].is_object()) bad("set must be an object {KEY: VALUE}");
    for (const auto& [key, value] : body["set"].items()) {
      std::string v;
      if (value.is_string())
        v = value.get<std::string>();
      else if (value.is_number() || value.is_boolean())
        v = value.dump();
      else
        bad("set." + key + " must be a string, number or boolean");
      overrides.push_back(key + "=" + v);
      set[key] = v;
    }
  }
  int bank_objects = 0, negative_objects = 0;
  double distill_alpha = 0;
  try {
    DetectorConfig config = with_overrides(load_config(config_name), overrides, "config " + config_name);
    if (body.contains("epochs")) config.epochs = static_cast<int>(integer(body, "epochs", "train job", 1, 1, 1000));
    if (body.contains("batch_size"))
      config.batch_size = static_cast<int>(integer(body, "batch_size", "train job", 1, 1, 64));
    config.validate();
    bank_objects = config.aug_bank_objects;
    negative_objects = config.aug_negative_objects;
    distill_alpha = config.distill_alpha;
  } catch (const Error& e) {
    invalid(e.what());
  }
  // The bank of real objects that aug_bank_objects pastes (labelled real trees under a data root), and the hard
  // negatives that aug_negative_objects pastes (trees of voxeld mine-negatives).
  for (const char* field : {"bank", "negatives"}) {
    out[field] = json::array();
    if (!body.contains(field)) continue;
    if (!body[field].is_array()) bad(std::string(field) + " must be a list of datasets {\"root\", \"split\"}");
    check_list_size(body[field], field);
    for (size_t i = 0; i < body[field].size(); ++i) {
      const std::string where = std::string(field) + "[" + std::to_string(i) + "]";
      if (body[field][i].is_object() && body[field][i].contains("synthkitti"))
        bad(where + " must be a real KITTI tree {\"root\", \"split\"}, not SynthKITTI");
      out[field].push_back(normalise_data(body[field][i], where, context, "train"));
    }
  }
  if (bank_objects > 0 && out["bank"].empty())
    invalid("aug_bank_objects = " + std::to_string(bank_objects) + " (config " + config_asked +
            " with its set) needs 'bank': labelled real datasets, or set aug_bank_objects to 0");
  if (negative_objects > 0 && out["negatives"].empty())
    invalid("aug_negative_objects = " + std::to_string(negative_objects) + " (config " + config_asked +
            " with its set) needs 'negatives': trees of voxeld mine-negatives, or set aug_negative_objects to 0");
  // Fine-tuning: the weights of a checkpoint by name, path or job.
  if (body.contains("init")) out["init"] = verified_checkpoint(body["init"], context, "init");
  // Distillation: the teacher's checkpoint (one model or an ensemble) by name, path or job.
  if (body.contains("teacher")) out["teacher"] = verified_checkpoint(body["teacher"], context, "teacher");
  if (distill_alpha > 0 && !out.contains("teacher"))
    invalid("distill_alpha > 0 (config " + config_asked +
            " with its set) needs 'teacher': a checkpoint {\"name\"}, {\"path\"} or {\"job\"}");
  if (distill_alpha == 0 && out.contains("teacher"))
    invalid("'teacher' needs distill_alpha > 0 in 'set' (the teacher's share of the score targets)");
  out["config"] = config_name;
  out["set"] = set;
  if (!body.contains("data") || !body["data"].is_array() || body["data"].empty())
    bad("train job needs 'data': a non-empty list of datasets");
  check_list_size(body["data"], "data");
  out["data"] = json::array();
  for (size_t i = 0; i < body["data"].size(); ++i)
    out["data"].push_back(normalise_data(body["data"][i], "data[" + std::to_string(i) + "]", context, "train"));
  out["val"] = json::array();
  if (body.contains("val")) {
    if (!body["val"].is_array()) bad("val must be a list of datasets");
    check_list_size(body["val"], "val");
    for (size_t i = 0; i < body["val"].size(); ++i)
      out["val"].push_back(normalise_data(body["val"][i], "val[" + std::to_string(i) + "]", context, "val"));
  }
  for (const char* key : {"epochs", "batch_size"}) {
    if (body.contains(key)) out[key] = integer(body, key, "train job", 0, 1, 1000);
  }
  out["seed"] = integer(body, "seed", "train job", 0, 0, 1L << 40);
  out["max_frames"] = integer(body, "max_frames", "train job", 0, 0, 1000000);
  out["val_every"] = integer(body, "val_every", "train job", 1, 1, 1000);
  // Early stopping on the validation (voxeld train --early-stop): {"patience": validations, "min_delta": AP points}.
  if (body.contains("early_stop")) {
    const json& e = body["early_stop"];
    if (!e.is_object()) bad("early_stop must be {\"patience\": N, \"min_delta\": AP points}");
    allow_only(e, "early_stop", {"patience", "min_delta"});
    if (out["val"].empty()) invalid("early_stop needs 'val': it stops on the validation's Car moderate 3D AP40");
    const long patience = integer(e, "patience", "early_stop", 3, 1, 1000);
    double min_delta = 1.0;
    if (e.contains("min_delta")) {
      if (!e["min_delta"].is_number()) bad("early_stop.min_delta must be a number of AP points");
      min_delta = e["min_delta"].get<double>();
      if (!(min_delta >= 0 && min_delta <= 100)) invalid("early_stop.min_delta must be in [0, 100] AP points");
    }
    out["early_stop"] = {{"patience", patience}, {"min_delta", min_delta}};
  }
  // Data-parallel ranks on this machine (voxeld train --local-ranks), each with the server's --job-threads.
  out["workers"] = integer(body, "workers", "train job", 1, 1, 16);
  double minutes = 2;
  if (body.contains("checkpoint_minutes")) {
    if (!body["checkpoint_minutes"].is_number()) bad("checkpoint_minutes must be a number");
    minutes = body["checkpoint_minutes"].get<double>();
    if (!(minutes > 0 && minutes <= 1440)) invalid("checkpoint_minutes must be in (0, 1440]");
  }
  out["checkpoint_minutes"] = minutes;
  if (body.contains("resume_from")) {
    const json& r = body["resume_from"];
    if (!r.is_object() || !r.contains("job") || !r["job"].is_number_integer() || r.size() != 1)
      bad("resume_from must be {\"job\": ID}");
    out["resume_from"] = {{"job", r["job"]}, {"checkpoint", context.job_checkpoint(r["job"].get<long>())}};
  }
  return out;
}

// The checkpoint an eval or eval-tracking job scores: the one it names, checked now, or the default served model.
std::string job_model(const json& body, const SpecContext& context) {
  if (body.contains("model")) return verified_checkpoint(body["model"], context, "model");
  if (context.current_model.empty())
    throw ApiError(ErrorType::Unavailable, "no model is served yet; name one with 'model'");
  return context.current_model;
}

json normalise_eval(const json& body, const SpecContext& context) {
  allow_only(
      body, "eval job",
      {"kind", "model", "data", "detections", "classes", "first_stage_only", "test_time_flip", "bootstrap", "plots"});
  json out = {{"kind", "eval"}};
  // With detections, results written elsewhere (KITTI result files, a directory a dataset) are scored as they are:
  // no model runs.
  const bool given = body.contains("detections");
  if (given && (body.contains("model") || body.contains("first_stage_only") || body.contains("test_time_flip")))
    bad("an eval job with 'detections' runs no model: 'model', 'first_stage_only' and 'test_time_flip' do not apply");
  if (!given) out["model"] = job_model(body, context);
  // One dataset, or several scored as one set (real frames of several trees): detection on each, one evaluation.
  if (!body.contains("data")) bad("eval job needs 'data': a dataset or a list of datasets");
  // Read in place: a copy of a client's JSON recurses as deep as it nests (the body's depth is limited as it parses).
  std::vector<const json*> entries;
  if (body["data"].is_array()) {
    for (const json& d : body["data"]) entries.push_back(&d);
  } else {
    entries.push_back(&body["data"]);
  }
  if (entries.empty()) bad("data must name at least one dataset");
  if (entries.size() > 16) bad("data lists " + std::to_string(entries.size()) + " datasets; at most 16");
  out["data"] = json::array();
  std::map<std::pair<std::string, std::string>, std::string> listed;  // (tree, frame id) -> where it was listed
  for (size_t i = 0; i < entries.size(); ++i) {
    const std::string where = body["data"].is_array() ? "data[" + std::to_string(i) + "]" : "data";
    json d = normalise_data(*entries[i], where, context, "val");
    // Each dataset's results have a directory of their own (trees all number their frames from 000000), so only
    // the same frame of the same tree twice would count twice. A SynthKITTI set is a tree of its own.
    if (entries.size() > 1 && !d.contains("synthkitti")) {
      const std::string root = d["root"].get<std::string>();
      const fs::path image_set = fs::path(root) / "ImageSets" / (d["split"].get<std::string>() + ".txt");
      const KittiIndex index = KittiIndex::open(root);
      const std::vector<std::string> ids =
          fs::exists(image_set) ? read_image_set(image_set.string()) : index.frame_ids("training");
      for (const std::string& id : ids) {
        const auto [it, fresh] = listed.emplace(std::make_pair(root, id), where);
        if (!fresh)
          invalid(where + ": frame " + id + " of " + root + " is in " + it->second +
                  " too; a frame scored twice would count twice");
      }
    }
    out["data"].push_back(d);
  }
  if (given) {
    const json& dets = body["detections"];
    if (!dets.is_array() || dets.size() != entries.size())
      bad("detections must be a list with a {\"root\": DIR} of KITTI result files for each dataset of 'data' (" +
          std::to_string(entries.size()) + ")");
    out["detections"] = json::array();
    for (size_t i = 0; i < dets.size(); ++i) {
      const std::string where = "detections[" + std::to_string(i) + "]";
      if (!dets[i].is_object()) bad(where + " must be an object {\"root\": DIR}");
      allow_only(dets[i], where, {"root"});
      if (out["data"][i].contains("synthkitti"))
        bad("data[" + std::to_string(i) + "]: a SynthKITTI set is written by the job, so it has no detections yet");
      out["detections"].push_back(context.data_roots->directory(text(dets[i], "root", where, ""), where + ".root"));
    }
  }
  out["classes"] = json::array({"Car", "Pedestrian", "Cyclist"});
  if (body.contains("classes")) {
    const json& c = body["classes"];
    if (!c.is_array() || c.empty()) bad("classes must be a non-empty list");
    // KITTI has 8 classes; a body of a million names once cost 17.5 s and every later GET /v1/jobs 21 MB.
    if (c.size() > kMaxListedClasses)
      bad("classes lists " + std::to_string(c.size()) + " names; at most " + std::to_string(kMaxListedClasses));
    std::set<std::string> seen;
    for (const json& name : c) {
      if (name.is_string() && !seen.insert(name.get<std::string>()).second)
        bad("classes lists '" + name.get<std::string>() + "' twice");
      if (!name.is_string() || !std::regex_match(name.get<std::string>(), std::regex("[A-Za-z_]+")))
        bad("classes must be KITTI class names");
    }
    out["classes"] = c;
  }
  out["first_stage_only"] = false;
  out["test_time_flip"] = false;
  if (body.contains("test_time_flip")) {
    if (!body["test_time_flip"].is_boolean()) bad("test_time_flip must be true or false");
    out["test_time_flip"] = body["test_time_flip"];
  }
  if (body.contains("first_stage_only")) {
    if (!body["first_stage_only"].is_boolean()) bad("first_stage_only must be true or false");
    out["first_stage_only"] = body["first_stage_only"];
  }
  // The precision-recall plots (PNG) beside the report: most of a small set's scoring time.
  out["plots"] = true;
  if (body.contains("plots")) {
    if (!body["plots"].is_boolean()) bad("plots must be true or false");
    out["plots"] = body["plots"];
  }
  // Every AP with its interval over this many resamplings of the frames (0: none).
  out["bootstrap"] = integer(body, "bootstrap", "eval job", 0, 0, 10000);
  return out;
}

// eval-tracking: the model and the tracker over sequences of a KITTI tracking tree, scored against its label_02.
json normalise_eval_tracking(const json& body, const SpecContext& context) {
  allow_only(body, "eval-tracking job", {"kind", "model", "data", "classes", "protocol", "tracker", "ego_motion"});
  json out = {{"kind", "eval-tracking"}};
  out["model"] = job_model(body, context);
  if (!body.contains("data") || !body["data"].is_object())
    bad("eval-tracking job needs 'data': {\"root\": DIR (SPLIT/velodyne/SSSS/), \"sequences\", \"labels\"}");
  const json& d = body["data"];
  allow_only(d, "data", {"root", "split", "sequences", "labels"});
  const std::string root = context.data_roots->directory(text(d, "root", "data", ""), "data.root");
  const std::string split = split_name(d, "data", "training");
  const fs::path velodyne = fs::path(root) / split / "velodyne";
  if (!fs::is_directory(velodyne))
    invalid("data.root: " + velodyne.string() + " is not a directory (a tracking tree holds SPLIT/velodyne/SSSS/)");
  const std::string labels = d.contains("labels")
                                 ? context.data_roots->directory(text(d, "labels", "data", ""), "data.labels")
                                 : (fs::path(root) / split / "label_02").string();
  if (!fs::is_directory(labels)) invalid("data.labels: " + labels + " is not a directory of SSSS.txt track labels");
  json sequences = json::array();
  if (d.contains("sequences")) {
    if (!d["sequences"].is_array() || d["sequences"].empty() || d["sequences"].size() > 64)
      bad("data.sequences must be a list of 1 to 64 sequence names");
    for (const json& sq : d["sequences"]) {
      if (!sq.is_string() || !std::regex_match(sq.get<std::string>(), std::regex("[0-9]{4}")))
        bad("data.sequences: each a four-digit sequence name, e.g. \"0013\"");
      const std::string name = sq.get<std::string>();
      if (!fs::is_directory(velodyne / name)) invalid("data.sequences: no scans at " + (velodyne / name).string());
      if (!fs::is_regular_file(fs::path(labels) / (name + ".txt")))
        invalid("data.sequences: no track labels at " + (fs::path(labels) / (name + ".txt")).string());
      sequences.push_back(name);
    }
  } else {
    for (const auto& e : fs::directory_iterator(velodyne))
      if (e.is_directory() && std::regex_match(e.path().filename().string(), std::regex("[0-9]{4}")))
        sequences.push_back(e.path().filename().string());
    std::sort(sequences.begin(), sequences.end());
    if (sequences.empty()) invalid("data.root: no SSSS/ sequence directories in " + velodyne.string());
    if (sequences.size() > 64)
      bad("data.root holds " + std::to_string(sequences.size()) + " sequences; name at most 64");
  }
  out["data"] = {{"root", root}, {"split", split}, {"sequences", sequences}, {"labels", labels}};
  out["classes"] = json::array({"Car", "Pedestrian"});
  if (body.contains("classes")) {
    const json& c = body["classes"];
    if (!c.is_array() || c.empty() || c.size() > 2) bad("classes must list Car, Pedestrian or both");
    for (const json& name : c)
      if (name != "Car" && name != "Pedestrian") bad("classes: the KITTI tracking benchmark scores Car and Pedestrian");
    out["classes"] = c;
  }
  out["protocol"] = text(body, "protocol", "eval-tracking job", "both");
  if (out["protocol"] != "devkit" && out["protocol"] != "trackeval" && out["protocol"] != "both")
    bad("protocol must be devkit, trackeval or both");
  out["ego_motion"] = text(body, "ego_motion", "eval-tracking job", "none");
  if (out["ego_motion"] != "none" && out["ego_motion"] != "icp") bad("ego_motion must be none or icp");
  TrackerOptions t;
  if (body.contains("tracker")) {
    const json& o = body["tracker"];
    if (!o.is_object()) bad("tracker must be an object");
    allow_only(o, "tracker", {"association", "max_misses", "min_hits", "birth_score", "min_score"});
    t.association = text(o, "association", "tracker", t.association);
    t.max_misses = static_cast<int>(integer(o, "max_misses", "tracker", t.max_misses, 0, 100));
    t.min_hits = static_cast<int>(integer(o, "min_hits", "tracker", t.min_hits, 1, 100));
    for (const auto& [key, value] :
         {std::pair<const char*, double*>{"birth_score", &t.birth_score}, {"min_score", &t.min_score}}) {
      if (!o.contains(key)) continue;
      if (!o[key].is_number()) bad(std::string("tracker.") + key + " must be a number");
      *value = o[key].get<double>();
      if (!(*value >= 0 && *value <= 1)) invalid(std::string("tracker.") + key + " must be in [0, 1]");
    }
    try {
      t.validate();
    } catch (const Error& e) {
      bad(e.what());
    }
  }
  out["tracker"] = {{"association", t.association},
                    {"max_misses", t.max_misses},
                    {"min_hits", t.min_hits},
                    {"birth_score", t.birth_score},
                    {"min_score", t.min_score}};
  return out;
}

std::string synth_dir(const std::string& datasets_dir, const json& s) {
  char name[128];
  std::snprintf(name, sizeof(name), "synthkitti_f%ld_s%ld_v%.3f", s["frames"].get<long>(), s["seed"].get<long>(),
                s["val_fraction"].get<double>());
  return (fs::path(datasets_dir) / name).string();
}

// The KITTI root of a dataset entry, adding its simulate step when it is SynthKITTI (once per distinct set).
// SynthKITTI sets live in the state directory's datasets/, shared by every job that names the same frames, seed
// and val fraction: the simulator writes the same bytes for them, so they are simulated once.
std::string dataset_root(const json& d, const std::string& datasets_dir, std::vector<JobCommand>& steps,
                         std::set<std::string>& simulated) {
  if (d.contains("root")) return d["root"].get<std::string>();
  const json& s = d["synthkitti"];
  const std::string dir = synth_dir(datasets_dir, s);
  // A set written completely by an earlier run (ImageSets are written last) is not simulated again.
  const bool complete = fs::exists(fs::path(dir) / "ImageSets" / "trainval.txt");
  if (!complete && simulated.insert(dir).second) {
    char fraction[32];
    std::snprintf(fraction, sizeof(fraction), "%.3f", s["val_fraction"].get<double>());
    steps.push_back({"simulate",
                     {"simulate", "--out", dir, "--frames", std::to_string(s["frames"].get<long>()), "--seed",
                      std::to_string(s["seed"].get<long>()), "--no-images", "--val-fraction", fraction}});
  }
  return dir;
}

}  // namespace

json normalise_job_request(const json& body, const SpecContext& context) {
  if (!body.is_object()) bad("body must be a JSON object with 'kind'");
  const std::string kind = body.contains("kind") && body["kind"].is_string() ? body["kind"].get<std::string>() : "";
  if (kind == "train") return normalise_train(body, context);
  if (kind == "eval") return normalise_eval(body, context);
  if (kind == "eval-tracking") return normalise_eval_tracking(body, context);
  bad("'kind' must be \"train\", \"eval\" or \"eval-tracking\"");
}

std::string train_checkpoint(const std::string& job_dir) {
  return (fs::path(job_dir) / "train" / "latest.ckpt").string();
}

std::vector<JobCommand> job_commands(const json& request, const std::string& job_dir, const std::string& datasets_dir,
                                     bool resume, int threads, const std::string& device) {
  std::vector<JobCommand> steps;
  std::set<std::string> simulated;
  const std::string progress = (fs::path(job_dir) / "progress.json").string();
  const std::string kind = request.at("kind").get<std::string>();
  if (kind == "train") {
    JobCommand train{"train", {"train", "--config", request["config"].get<std::string>()}};
    for (const auto& [key, value] : request["set"].items())
      train.args.insert(train.args.end(), {"--set", key + "=" + value.get<std::string>()});
    for (const json& d : request["data"]) {
      const std::string root = dataset_root(d, datasets_dir, steps, simulated);
      train.args.insert(train.args.end(), {"--data", root + ":" + d["split"].get<std::string>()});
    }
    for (const json& d : request["val"]) {
      const std::string root = dataset_root(d, datasets_dir, steps, simulated);
      train.args.insert(train.args.end(), {"--val", root + ":" + d["split"].get<std::string>()});
    }
    for (const auto& [field, flag] :
         {std::pair<const char*, const char*>{"bank", "--bank"}, {"negatives", "--negatives"}})
      for (const json& d : request.value(field, json::array()))
        train.args.insert(train.args.end(), {flag, d["root"].get<std::string>() + ":" + d["split"].get<std::string>()});
    if (request.contains("init")) train.args.insert(train.args.end(), {"--init", request["init"].get<std::string>()});
    if (request.contains("teacher"))
      train.args.insert(train.args.end(), {"--teacher", request["teacher"].get<std::string>()});
    train.args.insert(train.args.end(), {"--out", (fs::path(job_dir) / "train").string()});
    for (const auto& [key, flag] :
         {std::pair<const char*, const char*>{"epochs", "--epochs"}, {"batch_size", "--batch-size"}}) {
      if (request.contains(key)) train.args.insert(train.args.end(), {flag, std::to_string(request[key].get<long>())});
    }
    char minutes[32];
    std::snprintf(minutes, sizeof(minutes), "%g", request["checkpoint_minutes"].get<double>());
    train.args.insert(train.args.end(), {"--seed", std::to_string(request["seed"].get<long>()), "--max-frames",
                                         std::to_string(request["max_frames"].get<long>()), "--val-every",
                                         std::to_string(request["val_every"].get<long>()), "--checkpoint-minutes",
                                         minutes, "--threads", std::to_string(threads), "--progress-file", progress});
    if (request.contains("early_stop")) {
      char delta[32];
      std::snprintf(delta, sizeof(delta), "%g", request["early_stop"]["min_delta"].get<double>());
      train.args.insert(
          train.args.end(),
          {"--early-stop", std::to_string(request["early_stop"]["patience"].get<long>()), "--early-stop-delta", delta});
    }
    if (resume) train.args.push_back("--resume");
    // Requests stored before data-parallel jobs have no workers: one process.
    const long workers = request.value("workers", 1L);
    if (workers > 1) train.args.insert(train.args.end(), {"--local-ranks", std::to_string(workers)});
    if (device != "cpu") train.args.insert(train.args.end(), {"--device", device});
    steps.push_back(train);
    return steps;
  }
  if (kind == "eval-tracking") {
    const json& d = request["data"];
    std::string sequences, classes;
    for (const json& sq : d["sequences"]) sequences += (sequences.empty() ? "" : ",") + sq.get<std::string>();
    for (const json& c : request["classes"]) classes += (classes.empty() ? "" : ",") + c.get<std::string>();
    const std::string results = (fs::path(job_dir) / "results").string();
    const json& t = request["tracker"];
    char birth[32], least[32];
    std::snprintf(birth, sizeof(birth), "%g", t["birth_score"].get<double>());
    std::snprintf(least, sizeof(least), "%g", t["min_score"].get<double>());
    JobCommand track{"track",
                     {"track",
                      "--model",
                      request["model"].get<std::string>(),
                      "--data",
                      d["root"].get<std::string>(),
                      "--split",
                      d["split"].get<std::string>(),
                      "--sequences",
                      sequences,
                      "--out",
                      results,
                      "--ego-motion",
                      request["ego_motion"].get<std::string>(),
                      "--association",
                      t["association"].get<std::string>(),
                      "--max-misses",
                      std::to_string(t["max_misses"].get<int>()),
                      "--min-hits",
                      std::to_string(t["min_hits"].get<int>()),
                      "--birth-score",
                      birth,
                      "--min-score",
                      least,
                      "--threads",
                      std::to_string(threads),
                      "--progress-file",
                      progress}};
    steps.push_back(track);
    steps.push_back({"eval-tracking",
                     {"eval-tracking", "--gt", d["labels"].get<std::string>(), "--det", results, "--sequences",
                      sequences, "--classes", classes, "--protocol", request["protocol"].get<std::string>(), "--json",
                      (fs::path(job_dir) / "report.json").string()}});
    return steps;
  }
  // Stored requests of earlier versions hold one dataset object; newer ones a list.
  const json datasets = request["data"].is_array() ? request["data"] : json::array({request["data"]});
  // One result directory a dataset: frame ids of different trees may collide.
  const std::string results = (fs::path(job_dir) / "results").string();
  std::string classes;
  for (const json& c : request["classes"]) classes += (classes.empty() ? "" : ",") + c.get<std::string>();
  JobCommand eval{"eval", {"eval", "--classes", classes, "--json", (fs::path(job_dir) / "report.json").string()}};
  if (request.value("plots", true))
    eval.args.insert(eval.args.end(), {"--plots", (fs::path(job_dir) / "plots").string()});
  if (request.value("bootstrap", 0L) > 0)
    eval.args.insert(eval.args.end(), {"--bootstrap", std::to_string(request["bootstrap"].get<long>())});
  std::vector<std::string> image_sets, result_dirs;
  for (const json& d : datasets) {
    const std::string root = dataset_root(d, datasets_dir, steps, simulated);
    const std::string image_set = (fs::path(root) / "ImageSets" / (d["split"].get<std::string>() + ".txt")).string();
    // A SynthKITTI set is written by an earlier step, so its ImageSets file need not exist yet.
    const bool has_image_set = d.contains("synthkitti") || fs::exists(image_set);
    eval.args.insert(eval.args.end(), {"--gt", (fs::path(root) / "training" / "label_2").string()});
    // --frames pairs with each --gt; "all" (as for detect): every ground-truth frame of a tree without the file.
    image_sets.push_back(has_image_set ? image_set : "all");
    if (request.contains("detections")) {  // scored as given
      result_dirs.push_back(request["detections"][result_dirs.size()].get<std::string>());
      continue;
    }
    const std::string dataset_results = (fs::path(results) / std::to_string(result_dirs.size() + 1)).string();
    result_dirs.push_back(dataset_results);
    JobCommand detect{"detect",
                      {"detect", "--model", request["model"].get<std::string>(), "--data", root, "--frames",
                       has_image_set ? image_set : "all", "--out", dataset_results, "--threads",
                       std::to_string(threads), "--progress-file", progress}};
    if (request.value("first_stage_only", false)) detect.args.push_back("--first-stage-only");
    if (request.value("test_time_flip", false)) detect.args.push_back("--test-time-flip");
    if (device != "cpu") detect.args.insert(detect.args.end(), {"--device", device});
    steps.push_back(detect);
  }
  for (const std::string& f : image_sets) eval.args.insert(eval.args.end(), {"--frames", f});
  for (const std::string& r : result_dirs) eval.args.insert(eval.args.end(), {"--det", r});
  steps.push_back(eval);
  return steps;
}

uint64_t job_disk_estimate(const json& request, const std::string& datasets_dir) {
  uint64_t bytes = 256ull << 20;
  std::set<std::string> counted;
  for (const char* field : {"data", "val"}) {
    if (!request.contains(field)) continue;
    const json list = request[field].is_array() ? request[field] : json::array({request[field]});
    for (const json& d : list) {
      if (!d.is_object() || !d.contains("synthkitti")) continue;
      const std::string dir = synth_dir(datasets_dir, d["synthkitti"]);
      std::error_code ec;
      if (fs::exists(dir, ec) || !counted.insert(dir).second) continue;
      bytes += static_cast<uint64_t>(d["synthkitti"]["frames"].get<long>()) * (2ull << 20);
    }
  }
  return bytes;
}

}  // namespace voxeld::jobs
