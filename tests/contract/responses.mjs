// Every route of the running server, successes and errors, checked against openapi/openapi.yaml: the status is
// documented for the operation, the content type is one the response lists, and JSON bodies validate against the
// schema. Fails unless every operation answered at least once with success and every documented status was seen.
import SwaggerParser from "@apidevtools/swagger-parser";
import Ajv from "ajv";
import { execFileSync } from "node:child_process";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { startServer } from "./server.mjs";

const here = path.dirname(fileURLToPath(import.meta.url));
const source = path.join(here, "..", "..");
const binary = process.env.VOXELD_BINARY || path.join(source, "build", "release", "server", "voxeld");
if (!fs.existsSync(binary)) { console.error(`no voxeld binary at ${binary} (set VOXELD_BINARY)`); process.exit(1); }

const api = await SwaggerParser.dereference(path.join(source, "openapi", "openapi.yaml"));
const ajv = new Ajv({ strict: false, allErrors: true });
const failures = [];
const seen = new Map();  // "METHOD template" -> Set of statuses

function template(p) {
  const clean = p.split("?")[0];
  for (const t of Object.keys(api.paths)) {
    const re = new RegExp("^" + t.replace(/\{[^}]+\}/g, t.endsWith("{name}") ? "(.+)" : "([^/]+)") + "$");
    if (re.test(clean)) return t;
  }
  return null;
}

async function call(base, method, p, { body, type, key } = {}) {
  const headers = {};
  if (type) headers["Content-Type"] = type;
  if (key) headers["Authorization"] = "Bearer " + key;
  const res = await fetch(base + p, { method, headers, body, redirect: "manual" });
  const contentType = (res.headers.get("content-type") || "").split(";")[0].trim();
  const raw = Buffer.from(await res.arrayBuffer());
  const t = template(p);
  const label = `${method} ${p} -> ${res.status}`;
  const op = t && api.paths[t][method.toLowerCase()];
  if (!op) { failures.push(`${label}: no operation in the contract`); return { status: res.status, raw }; }
  const id = `${method} ${t}`;
  if (!seen.has(id)) seen.set(id, new Set());
  seen.get(id).add(String(res.status));
  const documented = op.responses[String(res.status)];
  if (!documented) { failures.push(`${label}: status not documented`); return { status: res.status, raw }; }
  let json = null;
  if (documented.content) {
    const media = documented.content[contentType];
    if (!media) failures.push(`${label}: content type '${contentType}' not documented`);
    if (contentType === "application/json") {
      try { json = JSON.parse(raw.toString()); } catch (e) { failures.push(`${label}: body is not JSON`); }
      if (json !== null && media && media.schema) {
        const validate = ajv.compile(media.schema);
        if (!validate(json)) failures.push(`${label}: ${ajv.errorsText(validate.errors)}`);
      }
    }
  }
  return { status: res.status, json, raw, contentType, location: res.headers.get("location") };
}

function expect(result, status, what) {
  if (result.status !== status) failures.push(`${what}: expected ${status}, got ${result.status}: ${result.raw.toString().slice(0, 200)}`);
  return result;
}

const tmp = fs.mkdtempSync(path.join(os.tmpdir(), "voxeld-contract-"));
const data = path.join(tmp, "data");
execFileSync(binary, ["simulate", "--out", data, "--frames", "6", "--seed", "5"], { stdio: "ignore" });
const models = path.join(tmp, "models");
fs.mkdirSync(models);
fs.copyFileSync(path.join(source, "model", "zoo", "cpu_default.ckpt"), path.join(models, "cpu_default.ckpt"));
const outside = path.join(tmp, "outside.bin");
fs.copyFileSync(path.join(data, "training", "velodyne", "000000.bin"), outside);
const K = "contract-key";
const cloud = fs.readFileSync(path.join(data, "training", "velodyne", "000000.bin"));
const calib = fs.readFileSync(path.join(data, "training", "calib", "000000.txt"));
const image = fs.readFileSync(path.join(data, "training", "image_2", "000000.png"));
const json = "application/json";

const server = await startServer(binary, ["--state-dir", path.join(tmp, "state"), "--data-root", data,
                                          "--model", path.join(source, "model", "zoo", "cpu_real_roi.ckpt"),
                                          "--model-dir", models, "--api-key", K, "--max-body-mb", "4"]);
const bare = await startServer(binary, ["--state-dir", path.join(tmp, "state2"), "--data-root", data, "--api-key", K,
                                        "--auth-all", "--model", path.join(tmp, "no-such.ckpt")],
                               { waitReady: false });
try {
  const u = server.url;
  // service
  for (const p of ["/health", "/ready", "/metrics", "/openapi.yaml", "/openapi.json", "/docs"])
    expect(await call(u, "GET", p), 200, p);
  // the viewer and what it reads
  const home = expect(await call(u, "GET", "/"), 302, "/ leads to the viewer");
  if (home.status === 302 && !(home.location || "").endsWith("/viewer")) failures.push("/: not led to /viewer");
  for (const p of ["/viewer", "/viewer/viewer.js", "/viewer/viewer.css", "/viewer/three.min.js"])
    expect(await call(u, "GET", p), 200, p);
  expect(await call(u, "GET", "/viewer/nope.js"), 404, "a file the viewer lacks");
  const q = root => "?" + new URLSearchParams({ root });
  const frames = expect(await call(u, "GET", "/v1/frames" + q(data)), 200, "frames of a root");
  if (frames.json && frames.json.total !== 6) failures.push(`frames: total ${frames.json.total}, the root has 6`);
  const page = expect(await call(u, "GET", "/v1/frames" + q(data) + "&set=val&offset=0&limit=1"), 200, "a page");
  if (page.json && (page.json.frames.length !== 1 || page.json.frames[0].id !== "000004"))
    failures.push("frames: set=val&limit=1 is not [000004]");
  expect(await call(u, "GET", "/v1/frames" + q(path.join(data, "training", "velodyne"))), 200, "a directory of scans");
  expect(await call(u, "GET", "/v1/frames"), 400, "frames without root");
  expect(await call(u, "GET", "/v1/frames" + q(tmp)), 403, "frames outside the roots");
  expect(await call(u, "GET", "/v1/frames" + q(path.join(data, "nope"))), 404, "frames of a missing directory");
  expect(await call(u, "GET", "/v1/frames" + q(data) + "&set=nope"), 404, "frames of a missing ImageSets file");
  expect(await call(u, "GET", "/v1/frames" + q(data) + "&limit=0"), 422, "frames with limit 0");
  expect(await call(u, "GET", "/v1/frames" + q("x".repeat(9000))), 414, "frames with a request line past 8 KiB");
  const frame = expect(await call(u, "GET", "/v1/frames/000001" + q(data)), 200, "one frame");
  const labelled = fs.readFileSync(path.join(data, "training", "label_2", "000001.txt"), "utf8").trim().split("\n")
    .filter(l => !l.startsWith("DontCare")).length;
  if (frame.json && frame.json.ground_truth.length !== labelled)
    failures.push(`frame: ${frame.json.ground_truth.length} ground-truth boxes, the label has ${labelled}`);
  expect(await call(u, "GET", "/v1/frames/000001"), 400, "a frame without root");
  expect(await call(u, "GET", "/v1/frames/000001" + q(tmp)), 403, "a frame outside the roots");
  expect(await call(u, "GET", "/v1/frames/999999" + q(data)), 404, "an unknown frame");
  const points = expect(await call(u, "POST", "/v1/points", { body: cloud, type: "application/octet-stream" }), 200,
                        "points of an upload");
  if (points.raw && Buffer.compare(points.raw, cloud) !== 0) failures.push("points: not the uploaded .bin back");
  // An ASCII PCD of three points: read through PCL, answered as .bin bytes.
  const pcd = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n" +
              "WIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n1 2 3 0.5\n4 5 6 0.25\n7 8 9 0\n";
  const fromPcd = expect(await call(u, "POST", "/v1/points?cloud_format=pcd", { body: pcd,
                                                                                 type: "application/octet-stream" }),
                         200, "points of a PCD upload");
  if (fromPcd.raw && (fromPcd.raw.length !== 48 || new Float32Array(fromPcd.raw.buffer, fromPcd.raw.byteOffset, 12)[4] !== 4))
    failures.push("points: the PCD's points did not come back");
  const pcdForm = new FormData();
  pcdForm.append("cloud", new Blob([pcd]), "three.pcd");
  expect(await call(u, "POST", "/v1/detect", { body: pcdForm }), 200, "detect a multipart PCD");
  expect(await call(u, "POST", "/v1/points", { body: JSON.stringify({ path: path.join(data, "training", "velodyne",
                                                                                        "000001.bin") }),
                                               type: json }), 200, "points by path");
  expect(await call(u, "POST", "/v1/points", { body: Buffer.alloc(0), type: "application/octet-stream" }), 400,
         "points of an empty body");
  expect(await call(u, "POST", "/v1/points?cloud_format=las", { body: cloud, type: "application/octet-stream" }), 400,
         "points of an unknown format");
  expect(await call(u, "POST", "/v1/points", { body: JSON.stringify({ path: outside }), type: json }), 403,
         "points outside the roots");
  expect(await call(u, "POST", "/v1/points", { body: JSON.stringify({ path: path.join(data, "missing.bin") }),
                                               type: json }), 404, "points of a missing file");
  expect(await call(u, "POST", "/v1/points", { body: Buffer.alloc(5 << 20), type: "application/octet-stream" }), 413,
         "points of an oversized body");
  expect(await call(u, "POST", "/v1/points", { body: "x", type: "text/plain" }), 415, "points of text/plain");
  // models
  expect(await call(u, "GET", "/v1/models"), 200, "models");
  expect(await call(u, "GET", "/v1/models/current"), 200, "current");
  const load = (body, key = K, type = json) => call(u, "POST", "/v1/models/load", { body, type, key });
  expect(await load(JSON.stringify({ name: "cpu_default.ckpt" })), 200, "load by name");
  expect(await load(JSON.stringify({ name: "a", path: "b" })), 400, "load with two fields");
  expect(await load(JSON.stringify({ name: "cpu_default.ckpt" }), "wrong"), 401, "load with a wrong key");
  expect(await load(JSON.stringify({ path: outside })), 403, "load outside the roots");
  expect(await load(JSON.stringify({ name: "nope.ckpt" })), 404, "load an unknown name");
  expect(await load("name=x", K, "text/plain"), 415, "load with text/plain");
  expect(await load(JSON.stringify({ path: path.join(data, "training", "calib", "000000.txt") })), 422,
         "load a file that is no checkpoint");
  // several models: a second under a name, detection by name, one model's info, unloading
  const second = expect(await load(JSON.stringify({ name: "cpu_default.ckpt", model: "second" })), 200,
                        "load a second model under a name");
  if (second.json && (second.json.name !== "second" || second.json.default !== false))
    failures.push("load under a name: not served as 'second', or made the default");
  const listed = expect(await call(u, "GET", "/v1/models"), 200, "models with two served");
  if (listed.json && listed.json.models.length !== 2) failures.push("models: two served models not listed");
  expect(await call(u, "GET", "/v1/models/second"), 200, "one served model");
  expect(await call(u, "GET", "/v1/models/nope"), 404, "an unknown served model");
  const byName = expect(await call(u, "POST", "/v1/detect?model=second", { body: cloud, type: "application/octet-stream" }),
                        200, "detect with a model named");
  if (byName.json && byName.json.model_name !== "second") failures.push("detect ?model=second: another model answered");
  expect(await call(u, "POST", "/v1/detect?model=nope", { body: cloud, type: "application/octet-stream" }), 404,
         "detect with an unknown model");
  expect(await call(u, "DELETE", "/v1/models/second"), 401, "unload without the key");
  expect(await call(u, "DELETE", "/v1/models/nope", { key: K }), 404, "unload an unknown model");
  expect(await call(u, "DELETE", "/v1/models/second", { key: K }), 200, "unload a model");
  const onlyOne = (await call(u, "GET", "/v1/models")).json;
  expect(await call(u, "DELETE", "/v1/models/" + onlyOne.default, { key: K }), 409, "unload the last model");
  // detection
  const det = (q, body, type) => call(u, "POST", "/v1/detect" + q, { body, type });
  const ok = expect(await det("", cloud, "application/octet-stream"), 200, "detect octet-stream");
  if (ok.json && !Array.isArray(ok.json.detections)) failures.push("detect: no detections list");
  const form = new FormData();
  form.append("cloud", new Blob([cloud]), "000000.bin");
  form.append("calib", new Blob([calib]), "000000.txt");
  form.append("image", new Blob([image]), "000000.png");
  expect(await det("?format=kitti", form), 200, "detect multipart kitti");
  const allAround = expect(await det("?fov=full", form), 200, "detect all around with a calibration (fov=full)");
  if (allAround.json && (allAround.json.fov !== "full" || typeof allAround.json.camera_view_note !== "string" ||
                         !allAround.json.detections.every(d => typeof d.in_camera_view === "boolean")))
    failures.push("detect fov=full: no fov, camera_view_note or in_camera_view");
  expect(await det("?fov=sideways", cloud, "application/octet-stream"), 400, "detect with an unknown fov");
  const png = expect(await det("?format=png&view=camera", form), 200, "detect camera picture");
  if (png.raw.subarray(1, 4).toString() !== "PNG") failures.push("detect png: not a PNG");
  expect(await det("", JSON.stringify({ path: path.join(data, "training", "velodyne", "000001.bin"),
                                        calib_path: path.join(data, "training", "calib", "000001.txt"),
                                        format: "json", score_threshold: 0.4 }), json), 200, "detect by path");
  expect(await det("", Buffer.alloc(0), "application/octet-stream"), 400, "detect an empty body");
  expect(await det("", JSON.stringify({ path: outside }), json), 403, "detect outside the roots");
  expect(await det("", JSON.stringify({ path: path.join(data, "missing.bin") }), json), 404, "detect a missing file");
  expect(await det("", Buffer.alloc(5 << 20), "application/octet-stream"), 413, "detect an oversized body");
  expect(await det("", "x", "text/plain"), 415, "detect text/plain");
  expect(await det("?classes=" + "Car,".repeat(2500), cloud, "application/octet-stream"), 414,
         "detect with a request line past 8 KiB");
  expect(await det("?score_threshold=2", cloud, "application/octet-stream"), 422, "detect a score threshold of 2");
  // tracking streams
  const streamFrame = (name, qs, body, type = "application/octet-stream", key) =>
    call(u, "POST", `/v1/streams/${name}/frames` + qs, { body, type, key });
  expect(await streamFrame("contract", "?timestamp=0", cloud), 200, "a stream's first frame");
  const tracked = expect(await streamFrame("contract", "?timestamp=0.1", cloud), 200, "a stream's second frame");
  if (tracked.json && !tracked.json.detections.every(d => "track_id" in d))
    failures.push("stream frame: a detection without track_id");
  expect(await streamFrame("contract", "?timestamp=0.1", cloud), 409, "a stream frame out of order");
  expect(await streamFrame("contract", "?pose=1,2", cloud), 400, "a stream frame with a pose of two numbers");
  expect(await streamFrame("other", "", JSON.stringify({ path: outside }), json), 403, "a stream frame outside the roots");
  expect(await streamFrame("other", "", JSON.stringify({ path: path.join(data, "missing.bin") }), json), 404,
         "a stream frame of a missing file");
  expect(await streamFrame("other", "", Buffer.alloc(5 << 20)), 413, "an oversized stream frame");
  expect(await streamFrame("other", "", "x", "text/plain"), 415, "a stream frame of text/plain");
  expect(await streamFrame("other", "?birth_score=2", cloud), 422, "a stream frame with a birth score of 2");
  expect(await call(u, "GET", "/v1/streams"), 200, "streams");
  expect(await call(u, "GET", "/v1/streams/contract"), 200, "a stream");
  expect(await call(u, "GET", "/v1/streams/nope"), 404, "an unknown stream");
  expect(await call(u, "DELETE", "/v1/streams/contract"), 200, "delete a stream");
  expect(await call(u, "DELETE", "/v1/streams/contract"), 404, "delete a deleted stream");
  // jobs
  const post = (body, key = K, type = json) => call(u, "POST", "/v1/jobs", { body, type, key });
  const train = expect(await post(JSON.stringify({ kind: "train", data: [{ synthkitti: { frames: 8, seed: 1 } }],
                                                   epochs: 1 })), 201, "train job");
  const evalJob = expect(await post(JSON.stringify({ kind: "eval", data: { root: data, split: "val" }, bootstrap: 20 })), 201,
                         "eval job (queued behind the train job)");
  expect(await call(u, "DELETE", `/v1/jobs/${evalJob.json.id}`, { key: K }), 200, "cancel a queued job");
  expect(await call(u, "DELETE", `/v1/jobs/${evalJob.json.id}`, { key: K }), 409, "cancel a cancelled job");
  expect(await post(JSON.stringify({ data: [] })), 400, "job without kind");
  expect(await post(JSON.stringify({ kind: "train", data: [{ root: data }] }), "bad"), 401, "job with a wrong key");
  expect(await post(JSON.stringify({ kind: "train", data: [{ root: tmp }] })), 403, "job outside the roots");
  expect(await post(JSON.stringify({ kind: "eval", model: { name: "nope.ckpt" }, data: { root: data } })), 404,
         "eval of an unknown model");
  expect(await post(JSON.stringify({ kind: "train", data: [{ root: data }], resume_from: { job: evalJob.json.id } })),
         409, "resume_from a job that is no finished train job");
  expect(await post("kind=train", K, "text/plain"), 415, "job with text/plain");
  expect(await post(JSON.stringify({ kind: "train", data: [{ root: data }], epochs: 0 })), 422, "zero epochs");
  expect(await call(u, "GET", "/v1/jobs"), 200, "job list");
  expect(await call(u, "GET", "/v1/cluster"), 200, "the cluster (one replica on SQLite)");
  expect(await call(u, "GET", "/v1/jobs?state=bogus"), 400, "job list with a bad state");
  expect(await call(u, "GET", "/v1/jobs/999999"), 404, "unknown job");
  const events = expect(await call(u, "GET", `/v1/jobs/${train.json.id}/events`), 200, "events");
  if (!events.raw.toString().includes("event: end")) failures.push("events: the stream did not end with 'end'");
  const done = expect(await call(u, "GET", `/v1/jobs/${train.json.id}`), 200, "finished train job");
  if (done.json && done.json.state !== "succeeded") failures.push(`train job ended ${done.json.state}: ${done.json.error}`);
  expect(await call(u, "POST", `/v1/jobs/${train.json.id}/resume`, { key: K, body: "" }), 409, "resume a succeeded job");
  expect(await call(u, "POST", `/v1/jobs/${evalJob.json.id}/resume`, { key: K, body: "" }), 200, "resume a cancelled job");
  expect(await call(u, "POST", "/v1/jobs/999999/resume", { key: K, body: "" }), 404, "resume an unknown job");
  expect(await call(u, "GET", `/v1/jobs/${evalJob.json.id}/events`), 200, "eval events");
  const evalDone = expect(await call(u, "GET", `/v1/jobs/${evalJob.json.id}`), 200, "finished eval job");
  if (evalDone.json && !(evalDone.json.report && evalDone.json.report.strict)) failures.push("eval job: no report");
  else if (evalDone.json && !(evalDone.json.report.bootstrap && evalDone.json.report.bootstrap.samples === 20))
    failures.push("eval job: no bootstrap in its report");
  expect(await call(u, "GET", `/v1/jobs/${train.json.id}/log`), 200, "log");
  expect(await call(u, "GET", `/v1/jobs/999999/log`), 404, "log of an unknown job");
  expect(await call(u, "GET", `/v1/jobs/${train.json.id}/artifacts`), 200, "artifacts");
  expect(await call(u, "GET", `/v1/jobs/999999/artifacts`), 404, "artifacts of an unknown job");
  expect(await call(u, "GET", `/v1/jobs/999999/events`), 404, "events of an unknown job");
  expect(await call(u, "GET", `/v1/jobs/${train.json.id}/artifacts/train/losses.csv`), 200, "artifact");
  expect(await call(u, "GET", `/v1/jobs/${train.json.id}/artifacts/steps.json`), 200, "a JSON list artifact");
  expect(await call(u, "GET", `/v1/jobs/${evalDone.json.id}/artifacts/report.json`), 200, "a JSON object artifact");
  expect(await call(u, "GET", `/v1/jobs/${train.json.id}/artifacts/nope.txt`), 404, "missing artifact");
  // URLs cannot climb out of a job (they are normalised), but a symlink inside the job directory could.
  fs.symlinkSync(path.join(tmp, "state", "jobs.sqlite"), path.join(tmp, "state", "jobs", String(train.json.id), "escape"));
  expect(await call(u, "GET", `/v1/jobs/${train.json.id}/artifacts/escape`), 403, "artifact outside the job");
  expect(await load(JSON.stringify({ job: evalJob.json.id })), 409, "load an eval job's checkpoint");
  expect(await load(JSON.stringify({ job: train.json.id })), 200, "load a train job's checkpoint");
  // An eval-tracking job: three simulated scans laid out as a KITTI tracking sequence with track labels.
  const trk = path.join(data, "tracking", "training");
  for (const sub of ["velodyne/0000", "calib", "label_02"]) fs.mkdirSync(path.join(trk, sub), { recursive: true });
  let trackLabels = "";
  for (let i = 0; i < 3; ++i) {
    const id = String(i).padStart(6, "0");
    fs.copyFileSync(path.join(data, "training", "velodyne", id + ".bin"), path.join(trk, "velodyne", "0000", id + ".bin"));
    fs.readFileSync(path.join(data, "training", "label_2", id + ".txt"), "utf8").trim().split("\n").forEach((line, k) => {
      if (line) trackLabels += `${i} ${line.startsWith("DontCare") ? -1 : 100 * i + k} ${line}\n`;
    });
  }
  fs.copyFileSync(path.join(data, "training", "calib", "000000.txt"), path.join(trk, "calib", "0000.txt"));
  fs.writeFileSync(path.join(trk, "label_02", "0000.txt"), trackLabels);
  const trackJob = expect(await post(JSON.stringify({ kind: "eval-tracking", model: { name: "cpu_default.ckpt" },
                                                      data: { root: path.join(data, "tracking") },
                                                      classes: ["Car"], tracker: { birth_score: 0.5 } })),
                         201, "an eval-tracking job");
  expect(await post(JSON.stringify({ kind: "eval-tracking", data: { root: path.join(data, "tracking") },
                                     protocol: "best" })), 400, "an eval-tracking job with an unknown protocol");
  expect(await call(u, "GET", `/v1/jobs/${trackJob.json.id}/events`), 200, "eval-tracking events");
  const trackDone = expect(await call(u, "GET", `/v1/jobs/${trackJob.json.id}`), 200, "finished eval-tracking job");
  if (trackDone.json && (trackDone.json.state !== "succeeded" || !trackDone.json.report ||
                         !trackDone.json.report.kitti_devkit || !trackDone.json.tracking_summary.car))
    failures.push(`eval-tracking job: ${trackDone.json.state} ${trackDone.json.error}, no report or summary`);
  const long = expect(await post(JSON.stringify({ kind: "train", data: [{ synthkitti: { frames: 8, seed: 1 } }],
                                                  epochs: 50 })), 201, "long train job");
  for (let i = 0; i < 600; ++i) {
    const j = (await call(u, "GET", `/v1/jobs/${long.json.id}`)).json;
    if (j && j.state === "running" && j.progress.step_name === "train") break;
    await new Promise(r => setTimeout(r, 100));
  }
  expect(await call(u, "DELETE", `/v1/jobs/${long.json.id}`, { key: K }), 202, "cancel a running job");
  expect(await call(u, "DELETE", `/v1/jobs/999999`, { key: K }), 404, "cancel an unknown job");
  expect(await call(u, "DELETE", `/v1/jobs/${long.json.id}`, { key: "bad" }), 401, "cancel with a wrong key");
  expect(await call(u, "POST", `/v1/jobs/${long.json.id}/resume`, { key: "bad", body: "" }), 401, "resume, wrong key");

  // A server on a full disk (a 2 MB file-size limit: SQLite's log reaches it after a few hundred records): the
  // writes a request needs answer 507; what was stored stays.
  const full = await startServer(binary, ["--state-dir", path.join(tmp, "state3"), "--api-key", K, "--model",
                                          path.join(models, "cpu_default.ckpt"), "--max-queued-jobs", "100000"],
                                 { wrap: ["prlimit", "--fsize=2097152", "--"] });
  try {
    const f = full.url;
    const job = JSON.stringify({ kind: "train", data: [{ synthkitti: { frames: 4, seed: 1 } }], epochs: 1 });
    const kept = expect(await call(f, "POST", "/v1/jobs", { key: K, type: json, body: job }), 201, "a job");
    const stopped = expect(await call(f, "POST", "/v1/jobs", { key: K, type: json, body: job }), 201, "a second job");
    expect(await call(f, "DELETE", `/v1/jobs/${stopped.json.id}`, { key: K }), 200, "cancel a queued job");
    let last = kept, queued = kept;
    for (let i = 0; i < 3000 && last.status === 201; ++i) {
      if (last.json) queued = last;
      last = await call(f, "POST", "/v1/jobs", { key: K, type: json, body: job });
    }
    expect(last, 507, "a job on a full disk");
    // An update needs fewer bytes than an insert, so one may still fit: cancel queued jobs (newest first) until a
    // cancel is refused, then resume cancelled ones until a resume is refused.
    let cancel = { status: 0 }, cancelledIds = [stopped.json.id];
    for (let id = queued.json.id; id > kept.json.id && cancel.status !== 507; --id) {
      cancel = await call(f, "DELETE", `/v1/jobs/${id}`, { key: K });
      if (cancel.status === 200) cancelledIds.push(id);
    }
    expect(cancel, 507, "cancel on a full disk");
    let resume = { status: 0 };
    for (const id of cancelledIds) {
      resume = await call(f, "POST", `/v1/jobs/${id}/resume`, { key: K, body: "" });
      if (resume.status === 507) break;
    }
    expect(resume, 507, "resume on a full disk");
    expect(await call(f, "GET", `/v1/jobs/${kept.json.id}`), 200, "a stored job on a full disk");
  } finally {
    await full.stop();
  }

  // A queue of one (--max-queued-jobs 1, a job running): a second submit, and a resume, are 429 with Retry-After.
  const capped = await startServer(binary, ["--state-dir", path.join(tmp, "state4"), "--api-key", K, "--model",
                                            path.join(models, "cpu_default.ckpt"), "--max-queued-jobs", "1"]);
  try {
    const c = capped.url;
    const job = JSON.stringify({ kind: "train", data: [{ synthkitti: { frames: 4, seed: 1 } }], epochs: 1 });
    const post = () => call(c, "POST", "/v1/jobs", { key: K, type: json, body: job });
    const first = expect(await post(), 201, "a job that runs");
    for (let i = 0; i < 100 && first.json; ++i) {
      const j = (await call(c, "GET", `/v1/jobs/${first.json.id}`)).json;
      if (j && j.state !== "queued") break;
      await new Promise(r => setTimeout(r, 100));
    }
    const second = expect(await post(), 201, "a job that waits");
    expect(await post(), 429, "a job past --max-queued-jobs");
    expect(await call(c, "DELETE", `/v1/jobs/${second.json.id}`, { key: K }), 200, "cancel the queued job");
    expect(await post(), 201, "a job in its place");
    expect(await call(c, "POST", `/v1/jobs/${second.json.id}/resume`, { key: K, body: "" }), 429,
           "a resume past --max-queued-jobs");
  } finally {
    await capped.stop();
  }

  // A server whose model never loads, with --auth-all: 503 and 401 answers.
  const b = bare.url;
  expect(await call(b, "GET", "/health"), 200, "health without a model");
  expect(await call(b, "GET", "/ready"), 503, "ready without a model");
  expect(await call(b, "GET", "/v1/models/current", { key: K }), 503, "current without a model");
  expect(await call(b, "GET", "/v1/models/any", { key: K }), 503, "a named model without a model");
  expect(await call(b, "POST", "/v1/detect", { key: K, body: cloud, type: "application/octet-stream" }), 503,
         "detect without a model");
  expect(await call(b, "POST", "/v1/streams/s/frames", { key: K, body: cloud, type: "application/octet-stream" }), 503,
         "a stream frame without a model");
  expect(await call(b, "POST", "/v1/streams/s/frames", { body: cloud, type: "application/octet-stream" }), 401,
         "a stream frame without a key (--auth-all)");
  expect(await call(b, "DELETE", "/v1/streams/s"), 401, "delete a stream without a key (--auth-all)");
  expect(await call(b, "POST", "/v1/jobs", { key: K, type: json,
                                            body: JSON.stringify({ kind: "eval", data: { root: data } }) }), 503,
         "eval of the served model without one");
  for (const p of ["/metrics", "/openapi.yaml", "/openapi.json", "/docs", "/v1/models", "/v1/models/current",
                   "/v1/models/any",
                   "/v1/jobs", "/v1/cluster", "/v1/jobs/1", "/v1/jobs/1/log", "/v1/jobs/1/artifacts", "/v1/jobs/1/events",
                   "/v1/jobs/1/artifacts/job.log", "/v1/streams", "/v1/streams/s"])
    expect(await call(b, "GET", p), 401, `${p} without a key (--auth-all)`);
  expect(await call(b, "POST", "/v1/detect", { body: cloud, type: "application/octet-stream" }), 401,
         "detect without a key (--auth-all)");
  expect(await call(b, "GET", "/viewer"), 200, "the viewer page needs no key (--auth-all)");
  for (const p of ["/v1/frames" + q(data), "/v1/frames/000001" + q(data)])
    expect(await call(b, "GET", p), 401, `${p} without a key (--auth-all)`);
  expect(await call(b, "POST", "/v1/points", { body: cloud, type: "application/octet-stream" }), 401,
         "points without a key (--auth-all)");
} finally {
  await server.stop();
  await bare.stop();
}

// Coverage: every operation answered, and every documented status was produced.
for (const [t, item] of Object.entries(api.paths)) {
  for (const method of ["get", "post", "delete"]) {
    if (!item[method]) continue;
    const id = `${method.toUpperCase()} ${t}`;
    const statuses = seen.get(id) || new Set();
    for (const status of Object.keys(item[method].responses))
      if (!statuses.has(status)) failures.push(`${id}: documented status ${status} never produced`);
  }
}
let checked = 0;
for (const s of seen.values()) checked += s.size;
fs.rmSync(tmp, { recursive: true, force: true });
if (failures.length) {
  console.error(`contract: ${failures.length} failures:\n  ` + failures.join("\n  "));
  process.exit(1);
}
console.log(`contract: ${seen.size} operations, ${checked} (operation, status) pairs, all as openapi.yaml says`);
