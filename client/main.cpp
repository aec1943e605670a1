// voxeld-client: detection, jobs and models of a running `voxeld serve`, from the shell.
// Exit codes: 0 done, 1 a job that ended without success (jobs wait), 2 usage, 3 no connection,
// 4 client-side error (a 4xx answer, an unreadable local file), 5 server-side error (a 5xx answer).
#include <unistd.h>
#include <CLI/CLI.hpp>

#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <sstream>
#include <string>
#include <vector>

#include "api.h"
#include "table1.h"
#include "track.h"

namespace fs = std::filesystem;
using namespace voxeld::client;

int main(int argc, char** argv) {
  // The server may refuse an upload from its headers (413) and close before the body is sent: that write is an
  // error the client reports, not a SIGPIPE that ends it without a word.
  signal(SIGPIPE, SIG_IGN);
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
    std::string calib, image, out_dir, format, view = "bev", classes, fov = "front", model;
    double score_threshold = -1, nms_iou = -1;
    bool first_stage_only = false, test_time_flip = false;
  } det;
  CLI::App* detect = app.add_subcommand("detect", "Detect objects in point clouds (uploaded)");
  detect
      ->add_option("files", det.files,
                   "Point clouds: KITTI .bin, .pcd or .ply (by extension, as the server reads them)")
      ->required()
      ->check(CLI::ExistingFile);
  detect->add_option("--calib", det.calib, "KITTI calib file: camera boxes, 2D boxes, alpha")->check(CLI::ExistingFile);
  detect->add_option("--image", det.image, "Camera image for --format png --view camera")->check(CLI::ExistingFile);
  detect
      ->add_option("--format", det.format,
                   "table (a line a detection; the default on a terminal), json (the default otherwise), kitti "
                   "(result lines, needs --calib) or png")
      ->check(CLI::IsMember({"table", "json", "kitti", "png"}));
  detect->add_option("--view", det.view, "Picture: bev or camera")->check(CLI::IsMember({"bev", "camera"}));
  detect->add_option("--out", det.out_dir, "Write one file a cloud here (STEM.json, STEM.txt or STEM.png)");
  detect->add_option("--score-threshold", det.score_threshold, "Drop detections scoring below this");
  detect->add_option("--nms-iou", det.nms_iou, "Final NMS IoU");
  detect->add_option("--classes", det.classes, "Keep only these classes (comma separated)");
  detect->add_flag("--first-stage-only", det.first_stage_only,
                   "A two-stage model answers with its dense head's (RPN's) own boxes");
  detect->add_flag("--test-time-flip", det.test_time_flip,
                   "Detect the cloud and its mirror image (y -> -y) and fuse the two views' boxes");
  detect->add_option("--model", det.model, "A served model's name (default: the server's default model)");
  detect->add_option("--fov", det.fov, "front (ahead; the camera's view with --calib) or full (all around the sensor)")
      ->check(CLI::IsMember({"front", "full"}))
      ->capture_default_str();

  TrackArgs trk;
  CLI::App* track = add_track_command(app, trk);
  StreamsArgs strm;
  CLI::App* streams = add_streams_command(app, strm);

  CLI::App* models = app.add_subcommand("models", "Models the server can serve (alone: the list)");
  bool models_json = false;
  models->add_flag("--json", models_json, "Print the server's JSON (the default when not on a terminal)");
  models->add_subcommand("list", "The served models, and the checkpoints of the server's model directory")
      ->add_flag("--json", models_json, "Print the server's JSON (the default when not on a terminal)");
  models->add_subcommand("current", "The default served model");
  std::string show_name, unload_name, load_name, load_path, load_as;
  long load_job = 0;
  bool load_default = false;
  models->add_subcommand("show", "One served model")->add_option("name", show_name, "Its name")->required();
  models->add_subcommand("unload", "Stop serving a model (requests already queued for it are answered)")
      ->add_option("name", unload_name, "Its name")
      ->required();
  CLI::App* load = models->add_subcommand(
      "load", "Load a checkpoint and serve it under a name (a name's old model serves until the new one is ready)");
  load->add_option("--as", load_as, "The name to serve it as (default: replace the default model)");
  load->add_flag("--default", load_default, "Make it the default model");
  auto* ln = load->add_option("--name", load_name, "A checkpoint in the model directory");
  auto* lp = load->add_option("--path", load_path, "A checkpoint under a data root");
  auto* lj = load->add_option("--job", load_job, "A succeeded train job's checkpoint");
  ln->excludes(lp)->excludes(lj);
  lp->excludes(lj);

  CLI::App* jobs = app.add_subcommand("jobs", "Training and evaluation jobs");
  jobs->require_subcommand(1);
  struct {
    std::string config = "cpu_default_roi";
    std::vector<std::string> data, val, set, bank, negatives;
    std::string init_name, init_path, teacher_name, teacher_path;
    int epochs = 0, batch_size = 0, max_frames = 0;
    long seed = 0, init_job = 0, teacher_job = 0;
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
  train->add_option("--negatives", tr.negatives,
                    "ROOT[:SPLIT] on the server: a tree of voxeld mine-negatives, whose hard negatives "
                    "aug_negative_objects pastes (repeatable)");
  auto* in = train->add_option("--init-name", tr.init_name, "Fine-tune from a checkpoint in the model directory");
  auto* ip = train->add_option("--init-path", tr.init_path, "Fine-tune from a checkpoint under a data root");
  auto* ij = train->add_option("--init-job", tr.init_job, "Fine-tune from a succeeded train job's checkpoint");
  in->excludes(ip)->excludes(ij);
  ip->excludes(ij);
  auto* tn = train->add_option("--teacher-name", tr.teacher_name,
                               "Distil a checkpoint in the model directory (with --set distill_alpha=A)");
  auto* tp = train->add_option("--teacher-path", tr.teacher_path, "Distil a checkpoint under a data root");
  auto* tj = train->add_option("--teacher-job", tr.teacher_job, "Distil a succeeded train job's checkpoint");
  tn->excludes(tp)->excludes(tj);
  tp->excludes(tj);
  train->add_flag("--wait", tr.wait, "Follow the job with a progress bar until it ends");
  struct {
    std::string model_name, model_path, model_served, classes;
    std::vector<std::string> data;
    long model_job = 0;
    bool wait = false, first_stage_only = false, test_time_flip = false;
  } ev;
  CLI::App* eval = jobs->add_subcommand("eval", "Start an eval job (KITTI AP11 / AP40 of a model on a dataset)");
  eval->add_option("--data", ev.data,
                   "ROOT[:SPLIT] on the server (default split val), or synthkitti:FRAMES[:SEED]; repeat to score "
                   "several KITTI trees as one set")
      ->required();
  eval->add_option("--model-name", ev.model_name, "A checkpoint in the model directory (default: the served one)");
  eval->add_option("--model-path", ev.model_path, "A checkpoint under a data root");
  eval->add_option("--model-job", ev.model_job, "A succeeded train job's checkpoint");
  eval->add_option("--model-served", ev.model_served, "A served model, by its name");
  eval->add_option("--classes", ev.classes, "Classes to evaluate (comma separated)");
  eval->add_flag("--first-stage-only", ev.first_stage_only,
                 "Score a two-stage model's dense head (RPN) alone: the second stage's gain");
  eval->add_flag("--test-time-flip", ev.test_time_flip, "Detect each frame and its mirror image, boxes fused");
  eval->add_flag("--wait", ev.wait, "Follow the job with a progress bar until it ends");
  struct {
    std::string root, labels, model_name, model_served, protocol, ego_motion, classes, sequences;
    double birth_score = -1;
    bool wait = false;
  } et;
  CLI::App* eval_tracking = jobs->add_subcommand(
      "eval-tracking",
      "Start an eval-tracking job (the model and the tracker on KITTI tracking sequences: CLEAR MOT, HOTA)");
  eval_tracking->add_option("--data", et.root, "A KITTI tracking tree on the server (training/velodyne/SSSS/)")
      ->required();
  eval_tracking->add_option("--sequences", et.sequences, "Sequences, comma separated (default: all)");
  eval_tracking->add_option("--labels", et.labels, "The label_02 directory (default: ROOT/training/label_02)");
  eval_tracking->add_option("--model-name", et.model_name, "A checkpoint in the model directory");
  eval_tracking->add_option("--model-served", et.model_served, "A served model, by its name");
  eval_tracking->add_option("--protocol", et.protocol, "devkit, trackeval or both (default both)");
  eval_tracking->add_option("--ego-motion", et.ego_motion, "none or icp");
  eval_tracking->add_option("--classes", et.classes, "Car, Pedestrian or both (comma separated)");
  eval_tracking->add_option("--birth-score", et.birth_score, "The tracker's birth score");
  eval_tracking->add_flag("--wait", et.wait, "Follow the job with a progress bar until it ends");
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
  CLI::App* cluster = jobs->add_subcommand("cluster", "The job store, the replicas alive and their jobs' leases");
  cluster->add_flag("--json", json_out, "Print JSON");

  Table1Options t1;
  t1.real = {"../shared/kitti:val", "../shared/kitti_extra:all"};
  CLI::App* table1 = app.add_subcommand(
      "reproduce-table1",
      "Run the seed's ablation (Table I) as train and eval jobs on the server and write the report (Markdown + PNGs)");
  table1->add_option("--out", t1.out, "The report; its PNGs go beside it")->capture_default_str();
  table1->add_option("--config", t1.config, "Base config of every row")->capture_default_str();
  table1->add_option("--frames", t1.frames, "SynthKITTI frames (80% train, 20% val)")->capture_default_str();
  table1->add_option("--data-seed", t1.data_seed, "SynthKITTI seed")->capture_default_str();
  table1->add_option("--epochs", t1.epochs, "Epochs of every row")->capture_default_str();
  table1
      ->add_option("--middle", t1.middle,
                   "3D convolutional middle layers of rows (d)-(f): conv3d (dense, VoxelNet's) or sparse (sparse "
                   "and submanifold convolutions, as the served models)")
      ->check(CLI::IsMember({"conv3d", "sparse"}))
      ->capture_default_str();
  table1->add_option("--seeds", t1.seeds, "Training seeds: the --seed-rows run with each, the others the first")
      ->delimiter(',')
      ->capture_default_str();
  table1->add_option("--seed-rows", t1.seed_rows, "Rows trained with every seed, of abcdef")->capture_default_str();
  table1
      ->add_option("--patience", t1.patience,
                   "Train every row to its plateau: validate each epoch, stop once 3D AP40 has not gained "
                   "--min-delta over this many validations (--epochs is then the cap; 0: a fixed budget)")
      ->capture_default_str();
  table1->add_option("--min-delta", t1.min_delta, "AP points a --patience gain needs")->capture_default_str();
  table1
      ->add_option("--real", t1.real,
                   "Real labelled KITTI trees ROOT:SPLIT on the server, scored as one set (repeatable; 'none' "
                   "skips)")
      ->capture_default_str();
  table1->add_option("--rows", t1.rows, "Rows to run, of abcdef")->capture_default_str();
  table1->add_option("--notes", t1.notes, "A Markdown file of notes on the results, put under the verdicts")
      ->check(CLI::ExistingFile);
  table1->add_flag("--resume", t1.resume,
                   "Continue a run cut short: take the rows measured in OUT's .rows.json beside it (on any server, "
                   "under the same options), reuse the succeeded jobs listed in its .jobs.json and resume the "
                   "interrupted, failed or cancelled ones where they stopped");
  table1->add_flag("--allow-existing-jobs", t1.allow_existing_jobs,
                   "Run on a server that already holds jobs (the report is then not from a clean state)");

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
      if (det.format.empty()) det.format = isatty(STDOUT_FILENO) ? "table" : "json";
      const bool table = det.format == "table";
      std::string query = "?format=" + std::string(table ? "json" : det.format) + "&view=" + det.view;
      if (det.score_threshold >= 0) query += "&score_threshold=" + std::to_string(det.score_threshold);
      if (det.nms_iou >= 0) query += "&nms_iou=" + std::to_string(det.nms_iou);
      if (det.first_stage_only) query += "&first_stage_only=true";
      if (det.fov != "front") query += "&fov=" + det.fov;
      if (!det.model.empty()) query += "&model=" + det.model;
      if (det.test_time_flip) query += "&test_time_flip=true";
      if (!det.classes.empty()) query += "&classes=" + det.classes;
      json all = json::array();
      for (const std::string& file : det.files) {
        httplib::MultipartFormDataItems items = {
            {"cloud", read_local(file), fs::path(file).filename().string(), "application/octet-stream"}};
        if (!det.calib.empty()) items.push_back({"calib", read_local(det.calib), "calib.txt", "text/plain"});
        if (!det.image.empty()) items.push_back({"image", read_local(det.image), "image.png", "image/png"});
        const auto r = api.post_multipart("/v1/detect" + query, items);
        const std::string stem = fs::path(file).stem().string();
        if (table) {
          print_detections_table(file, json::parse(r->body));
        } else if (!det.out_dir.empty()) {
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
    if (track->parsed()) return run_track(api, trk);
    if (streams->parsed()) return run_streams(api, strm);
    if (models->parsed()) {
      if (models->get_subcommands().empty() || models->got_subcommand("list")) {
        const json listing = api.get_json("/v1/models");
        if (models_json || !isatty(STDOUT_FILENO))
          print_json(listing);
        else
          print_models_table(listing);
      } else if (models->got_subcommand("current")) {
        print_json(api.get_json("/v1/models/current"));
      } else if (models->got_subcommand("show")) {
        print_json(api.get_json("/v1/models/" + show_name));
      } else if (models->got_subcommand("unload")) {
        print_json(api.del("/v1/models/" + unload_name));
      } else {
        if (load_name.empty() && load_path.empty() && load_job == 0)
          throw Failure{kUsage, "models load needs one of --name, --path or --job"};
        json body = !load_name.empty()   ? json{{"name", load_name}}
                    : !load_path.empty() ? json{{"path", fs::absolute(load_path).string()}}
                                         : json{{"job", load_job}};
        if (!load_as.empty()) body["model"] = load_as;
        if (load_default) body["default"] = true;
        const json m = api.post_json("/v1/models/load", body);
        std::printf("serving %s as %s%s (checksum %s, config %s, classes %s)\n", m.value("path", "").c_str(),
                    m.value("name", "").c_str(), m.value("default", false) ? ", the default" : "",
                    m.value("checksum", "").c_str(), m.value("config_name", "").c_str(),
                    m.contains("classes") ? m["classes"].dump().c_str() : "[]");
      }
      return 0;
    }
    if (train->parsed()) {
      json body = {{"kind", "train"}, {"config", tr.config}, {"data", json::array()}, {"val", json::array()}};
      for (const auto& d : tr.data) body["data"].push_back(dataset(d, "train"));
      for (const auto& d : tr.val) body["val"].push_back(dataset(d, "val"));
      for (const auto& d : tr.bank) body["bank"].push_back(dataset(d, "train"));
      for (const auto& d : tr.negatives) body["negatives"].push_back(dataset(d, "train"));
      // A checkpoint by name (model directory), path or job: at most one is given (the options exclude each other).
      auto checkpoint = [&](const char* field, const std::string& name, const std::string& path, long job) {
        if (!name.empty()) body[field] = {{"name", name}};
        if (!path.empty()) body[field] = {{"path", fs::absolute(path).string()}};
        if (job > 0) body[field] = {{"job", job}};
      };
      checkpoint("init", tr.init_name, tr.init_path, tr.init_job);
      checkpoint("teacher", tr.teacher_name, tr.teacher_path, tr.teacher_job);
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
      json body = {{"kind", "eval"}};
      if (ev.data.size() == 1) {
        body["data"] = dataset(ev.data[0], "val");
      } else {
        for (const std::string& d : ev.data) body["data"].push_back(dataset(d, "val"));
      }
      if (!ev.model_name.empty()) body["model"] = {{"name", ev.model_name}};
      if (!ev.model_path.empty()) body["model"] = {{"path", fs::absolute(ev.model_path).string()}};
      if (ev.model_job > 0) body["model"] = {{"job", ev.model_job}};
      if (!ev.model_served.empty()) body["model"] = {{"served", ev.model_served}};
      if (ev.first_stage_only) body["first_stage_only"] = true;
      if (ev.test_time_flip) body["test_time_flip"] = true;
      if (!ev.classes.empty()) {
        body["classes"] = json::array();
        std::stringstream ss(ev.classes);
        for (std::string c; std::getline(ss, c, ',');) body["classes"].push_back(c);
      }
      const json job = api.post_json("/v1/jobs", body);
      std::printf("job %ld %s\n", job.value("id", 0L), job.value("state", "").c_str());
      return ev.wait ? wait_job(api, job.value("id", 0L), false) : 0;
    }
    if (eval_tracking->parsed()) {
      json body = {{"kind", "eval-tracking"}, {"data", {{"root", et.root}}}};
      const auto list = [](const std::string& csv) {
        json out = json::array();
        std::stringstream ss(csv);
        for (std::string item; std::getline(ss, item, ',');) out.push_back(item);
        return out;
      };
      if (!et.sequences.empty()) body["data"]["sequences"] = list(et.sequences);
      if (!et.labels.empty()) body["data"]["labels"] = et.labels;
      if (!et.model_name.empty()) body["model"] = {{"name", et.model_name}};
      if (!et.model_served.empty()) body["model"] = {{"served", et.model_served}};
      if (!et.protocol.empty()) body["protocol"] = et.protocol;
      if (!et.ego_motion.empty()) body["ego_motion"] = et.ego_motion;
      if (!et.classes.empty()) body["classes"] = list(et.classes);
      if (et.birth_score >= 0) body["tracker"] = {{"birth_score", et.birth_score}};
      const json job = api.post_json("/v1/jobs", body);
      std::printf("job %ld %s\n", job.value("id", 0L), job.value("state", "").c_str());
      if (!et.wait) return 0;
      const int code = wait_job(api, job.value("id", 0L), false);
      const json done = api.get_json("/v1/jobs/" + std::to_string(job.value("id", 0L)));
      if (done.contains("tracking_summary")) print_json(done["tracking_summary"]);
      return code;
    }
    if (table1->parsed()) {
      if (t1.real.size() == 1 && t1.real[0] == "none") t1.real.clear();
      if (t1.rows.find_first_not_of("abcdef") != std::string::npos || t1.rows.empty())
        throw Failure{kUsage, "--rows takes letters of abcdef, got '" + t1.rows + "'"};
      return reproduce_table1(api, t1);
    }
    const std::string job_path = "/v1/jobs/" + std::to_string(job_id);
    if (list->parsed()) {
      const json j = api.get_json("/v1/jobs" + (state_filter.empty() ? "" : "?state=" + state_filter));
      if (json_out)
        print_json(j);
      else
        print_jobs(j["jobs"]);
    } else if (cluster->parsed()) {
      const json c = api.get_json("/v1/cluster");
      if (json_out) {
        print_json(c);
      } else {
        std::printf("store %s (%s), %ld queued, leases of %g s; answered by %s\n", c.value("store", "").c_str(),
                    c.value("shared", false) ? "shared" : "this server's own", c.value("queued", 0L),
                    c.value("lease_seconds", 0.0), c.value("replica", "").c_str());
        for (const json& r : c["replicas"]) {
          std::string running;
          for (const json& id : r["running"]) running += (running.empty() ? "" : ",") + std::to_string(id.get<long>());
          std::printf("  %-24s %-21s %-5s up to %d job(s), running %s\n", r.value("id", "").c_str(),
                      r.value("address", "").c_str(), r.value("alive", false) ? "alive" : "late",
                      r.value("max_running", 0), running.empty() ? "none" : running.c_str());
        }
      }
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
