// voxeld's web viewer: point clouds and 3D boxes (three.js), and training / evaluation jobs with their live
// progress. Every request goes to this server's own API, with the API key (kept in sessionStorage only) as the
// Bearer header. State the tests read is exposed as data attributes (#scene, #drawn-boxes, #job-progress).
"use strict";

const $ = id => document.getElementById(id);
const KEY_STORE = "voxeld-api-key";

// ---------------------------------------------------------------------------------------------------------------
// The API

class ApiFailure extends Error {
  constructor(status, message) { super(message); this.status = status; }
}

function authHeaders(extra = {}) {
  const key = sessionStorage.getItem(KEY_STORE);
  return key ? { ...extra, Authorization: "Bearer " + key } : extra;
}

async function failureOf(res) {
  let message = `${res.status} ${res.statusText}`;
  try {
    const body = await res.json();
    if (body && body.error && body.error.message) message = `${res.status} ${body.error.type}: ${body.error.message}`;
  } catch (e) { /* not JSON: keep the status line */ }
  return new ApiFailure(res.status, message);
}

// fetch() on the server's API; throws ApiFailure with the server's JSON error message for every non-2xx answer.
async function api(method, path, { json, body, as = "json", signal } = {}) {
  const init = { method, headers: authHeaders(), signal };
  if (json !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(json);
  } else if (body !== undefined) {
    init.body = body;
  }
  const res = await fetch(path, init);
  if (!res.ok) throw await failureOf(res);
  if (as === "json") return res.json();
  if (as === "arraybuffer") return res.arrayBuffer();
  if (as === "blob") return res.blob();
  return res;
}

function showError(message) {
  const box = $("error");
  box.textContent = message;
  box.hidden = false;
}

function clearError() {
  $("error").hidden = true;
  $("error").textContent = "";
}

const fmt = (v, digits = 2) => (typeof v === "number" ? v.toFixed(digits) : "-");

// ---------------------------------------------------------------------------------------------------------------
// The 3D scene: LiDAR frame (x forward, y left, z up), rendered on demand

const CLASS_COLOURS = { Car: 0xff5a36, Van: 0xff9a36, Truck: 0xffc836, Pedestrian: 0x36c8ff, Cyclist: 0xd236ff };
const TRUTH_COLOUR = 0x3cff6e;

const scene = {
  renderer: null, world: null, perspective: null, orthographic: null, orbit: null, pan: null, bev: false,
  points: null, boxes: null, truth: null,
  cloud: null,       // Float32Array (N * 4)
  detections: [],    // the API's detections
  groundTruth: [],   // the frame's labels as LiDAR boxes
};

function initScene() {
  const host = $("scene");
  scene.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  scene.renderer.setPixelRatio(window.devicePixelRatio || 1);
  scene.renderer.setClearColor(0x0b0c10);
  host.appendChild(scene.renderer.domElement);
  scene.world = new THREE.Scene();
  scene.perspective = new THREE.PerspectiveCamera(55, 1, 0.1, 500);
  scene.perspective.up.set(0, 0, 1);
  scene.perspective.position.set(-12, 0, 9);
  scene.orbit = new THREE.OrbitControls(scene.perspective, scene.renderer.domElement);
  scene.orbit.target.set(14, 0, 0);
  scene.orbit.screenSpacePanning = true;
  scene.orbit.addEventListener("change", render);
  // Bird's-eye view: straight down, x (forward) up the screen; pan and zoom, no rotation.
  scene.orthographic = new THREE.OrthographicCamera(-40, 40, 40, -40, 0.1, 500);
  scene.orthographic.up.set(1, 0, 0);
  scene.orthographic.position.set(25, 0, 100);
  scene.pan = new THREE.OrbitControls(scene.orthographic, scene.renderer.domElement);
  scene.pan.target.set(25, 0, 0);
  scene.pan.enableRotate = false;
  scene.pan.screenSpacePanning = true;
  scene.pan.enabled = false;
  scene.pan.addEventListener("change", render);
  scene.orbit.update();
  scene.pan.update();
  const axes = new THREE.AxesHelper(2);
  scene.world.add(axes);
  new ResizeObserver(resize).observe(host);
  resize();
}

function resize() {
  const host = $("scene");
  const w = Math.max(host.clientWidth, 1), h = Math.max(host.clientHeight, 1);
  scene.renderer.setSize(w, h);
  scene.perspective.aspect = w / h;
  scene.perspective.updateProjectionMatrix();
  const half = 35;
  scene.orthographic.left = -half * w / h;
  scene.orthographic.right = half * w / h;
  scene.orthographic.top = half;
  scene.orthographic.bottom = -half;
  scene.orthographic.updateProjectionMatrix();
  render();
}

function render() {
  if (scene.renderer) scene.renderer.render(scene.world, scene.bev ? scene.orthographic : scene.perspective);
}

// A colour ramp (blue - cyan - green - yellow - red) for t in [0, 1].
function ramp(t, out, i) {
  t = Math.min(Math.max(t, 0), 1);
  const r = Math.min(Math.max(1.5 - Math.abs(4 * t - 3), 0), 1);
  const g = Math.min(Math.max(1.5 - Math.abs(4 * t - 2), 0), 1);
  const b = Math.min(Math.max(1.5 - Math.abs(4 * t - 1), 0), 1);
  out[i] = r; out[i + 1] = g; out[i + 2] = b;
}

function drawPoints() {
  if (scene.points) { scene.world.remove(scene.points); scene.points.geometry.dispose(); scene.points = null; }
  const c = scene.cloud;
  if (!c) return;
  const n = c.length / 4;
  const position = new Float32Array(n * 3), colour = new Float32Array(n * 3);
  const by = $("colour-by").value;
  for (let i = 0; i < n; ++i) {
    const x = c[4 * i], y = c[4 * i + 1], z = c[4 * i + 2], r = c[4 * i + 3];
    position[3 * i] = x; position[3 * i + 1] = y; position[3 * i + 2] = z;
    const t = by === "height" ? (z + 2.5) / 4 : by === "range" ? Math.hypot(x, y) / 60 : r;
    ramp(t, colour, 3 * i);
  }
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(position, 3));
  geometry.setAttribute("color", new THREE.BufferAttribute(colour, 3));
  const material = new THREE.PointsMaterial({ size: Number($("point-size").value), sizeAttenuation: false,
                                              vertexColors: THREE.VertexColors });
  scene.points = new THREE.Points(geometry, material);
  scene.world.add(scene.points);
}

// The 8 corners of [x, y, z, dx, dy, dz, heading]: bottom face 0-3, top face 4-7, 0-1 the front edge.
function corners(box) {
  const [x, y, z, dx, dy, dz, heading] = box;
  const c = Math.cos(heading), s = Math.sin(heading);
  const local = [[1, 1], [1, -1], [-1, -1], [-1, 1]];
  const out = [];
  for (const zz of [-dz / 2, dz / 2]) {
    for (const [a, b] of local) {
      const lx = a * dx / 2, ly = b * dy / 2;
      out.push(new THREE.Vector3(x + c * lx - s * ly, y + s * lx + c * ly, z + zz));
    }
  }
  return out;
}

function boxLines(box, colour) {
  const k = corners(box);
  const edges = [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7],
                 [0, 5], [1, 4]];  // the crossed front face shows the heading
  const vertices = [];
  for (const [a, b] of edges) vertices.push(k[a].x, k[a].y, k[a].z, k[b].x, k[b].y, k[b].z);
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(vertices), 3));
  return new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color: colour }));
}

function textSprite(text, colour) {
  const canvas = document.createElement("canvas");
  canvas.width = 256; canvas.height = 64;
  const g = canvas.getContext("2d");
  g.font = "bold 34px sans-serif";
  g.fillStyle = "#" + colour.toString(16).padStart(6, "0");
  g.fillText(text, 4, 44);
  const sprite = new THREE.Sprite(new THREE.SpriteMaterial({ map: new THREE.CanvasTexture(canvas), depthTest: false }));
  sprite.scale.set(4, 1, 1);
  return sprite;
}

function disposeGroup(group) {
  if (!group) return;
  scene.world.remove(group);
  group.traverse(o => {
    if (o.geometry) o.geometry.dispose();
    if (o.material) { if (o.material.map) o.material.map.dispose(); o.material.dispose(); }
  });
}

function drawBoxes() {
  disposeGroup(scene.boxes);
  disposeGroup(scene.truth);
  const minimum = Number($("score-min").value);
  scene.boxes = new THREE.Group();
  const list = $("drawn-boxes");
  list.textContent = "";
  const rows = $("det-table").tBodies[0];
  rows.textContent = "";
  let drawn = 0;
  let arrows = 0;
  for (const d of scene.detections) {
    if (d.score < minimum) continue;
    const colour = CLASS_COLOURS[d.label] || 0xffffff;
    scene.boxes.add(boxLines(d.box, colour));
    const tracked = typeof d.track_id === "number";
    const speed = tracked ? Math.hypot(d.velocity[0], d.velocity[1]) : 0;
    const text = tracked ? `#${d.track_id} ${d.label} ${speed.toFixed(1)} m/s` : `${d.label} ${d.score.toFixed(2)}`;
    const label = textSprite(text, colour);
    label.position.set(d.box[0], d.box[1], d.box[2] + d.box[5] / 2 + 0.6);
    scene.boxes.add(label);
    if (tracked && speed > 0.5) {
      // Where the object is in a second at its velocity.
      const dir = new THREE.Vector3(d.velocity[0], d.velocity[1], 0).normalize();
      const from = new THREE.Vector3(d.box[0], d.box[1], d.box[2] + d.box[5] / 2);
      scene.boxes.add(new THREE.ArrowHelper(dir, from, Math.min(speed, 30), colour, 0.8, 0.5));
      ++arrows;
    }
    const li = document.createElement("li");
    li.dataset.label = d.label;
    li.dataset.score = String(d.score);
    li.dataset.box = JSON.stringify(d.box);
    list.appendChild(li);
    const tr = rows.insertRow();
    for (const v of [tracked ? `#${d.track_id}` : "", d.label, fmt(d.score, 3), fmt(d.box[0]), fmt(d.box[1]), fmt(d.box[2]), fmt(d.box[3]),
                     fmt(d.box[4]), fmt(d.box[5]), fmt(d.box[6])])
      tr.insertCell().textContent = v;
    ++drawn;
  }
  // Trails: each live track's centres over the frames tracked so far (in the sensor's frame).
  let trails = 0;
  const live = new Set(scene.detections.filter(d => typeof d.track_id === "number").map(d => d.track_id));
  for (const [id, trail] of tracking.trails) {
    if (!live.has(id) || trail.points.length < 2) continue;
    const geometry = new THREE.BufferGeometry().setFromPoints(trail.points.map(p => new THREE.Vector3(...p)));
    scene.boxes.add(new THREE.Line(geometry, new THREE.LineBasicMaterial({ color: CLASS_COLOURS[trail.label] || 0xffffff })));
    ++trails;
  }
  scene.world.add(scene.boxes);
  scene.truth = new THREE.Group();
  let truth = 0;
  if ($("show-truth").checked) {
    for (const g of scene.groundTruth) {
      scene.truth.add(boxLines(g.box, TRUTH_COLOUR));
      ++truth;
    }
  }
  scene.world.add(scene.truth);
  $("scene").dataset.drawnBoxes = String(drawn);
  $("scene").dataset.trails = String(trails);
  $("scene").dataset.arrows = String(arrows);
  $("scene").dataset.truthBoxes = String(truth);
  $("det-count").textContent = `(${drawn} of ${scene.detections.length})`;
  render();
}

function showTimings(t) {
  const body = $("timing-table").tBodies[0];
  body.textContent = "";
  for (const stage of ["voxelize", "vfe", "backbone_3d", "backbone_2d", "dense_head", "roi_head", "postprocess",
                       "total"]) {
    const tr = body.insertRow();
    tr.insertCell().textContent = stage;
    tr.insertCell().textContent = fmt(t[stage], 1);
  }
}

// ---------------------------------------------------------------------------------------------------------------
// Detection: an uploaded file, or a frame under one of the server's data roots

let lastSource = null;
let detectionRun = 0;

function firstStageOnly() { return $("first-stage").checked; }
function fieldOfView() { return $("fov-full").checked ? "full" : "front"; }
function pickedModel() { return $("model-pick").value; }  // "" until the models are listed: the default

async function detect(source) {
  lastSource = source;
  ++tracking.run;  // a plain detection ends any tracking run
  tracking.trails = new Map();
  const run = ++detectionRun;
  const sceneEl = $("scene");
  sceneEl.dataset.state = "loading";
  $("scene-hint").textContent = "Detecting...";
  $("scene-hint").hidden = false;
  clearError();
  try {
    let detections, points, truth = [], camera = null;
    if (source.kind === "upload") {
      const form = () => { const f = new FormData(); f.append("cloud", source.file, source.file.name); return f; };
      const params = new URLSearchParams();
      if (firstStageOnly()) params.set("first_stage_only", "true");
      if (fieldOfView() === "full") params.set("fov", "full");
      if (pickedModel()) params.set("model", pickedModel());
      const query = params.toString() ? "?" + params.toString() : "";
      [detections, points] = await Promise.all([
        api("POST", "/v1/detect" + query, { body: form() }),
        api("POST", "/v1/points", { body: form(), as: "arraybuffer" })]);
    } else {
      const f = source.frame;
      const request = { path: f.cloud, first_stage_only: firstStageOnly(), fov: fieldOfView() };
      if (pickedModel()) request.model = pickedModel();
      if (f.calib) request.calib_path = f.calib;
      const jobs = [api("POST", "/v1/detect", { json: request }),
                    api("POST", "/v1/points", { json: { path: f.cloud }, as: "arraybuffer" }),
                    api("GET", `/v1/frames/${encodeURIComponent(f.id)}?` +
                        new URLSearchParams({ root: source.root, split: source.split }))];
      if (f.calib && f.image)
        jobs.push(api("POST", "/v1/detect", { json: { ...request, image_path: f.image, format: "png", view: "camera" },
                                             as: "blob" }));
      const answers = await Promise.all(jobs);
      [detections, points] = answers;
      truth = answers[2].ground_truth;
      camera = answers[3] || null;
    }
    if (run !== detectionRun) return;  // a newer request replaced this one
    scene.cloud = new Float32Array(points);
    scene.detections = detections.detections;
    scene.groundTruth = truth;
    showTimings(detections.timings_ms);
    const figure = $("camera-figure");
    if (camera) {
      const img = $("camera-image");
      if (img.src) URL.revokeObjectURL(img.src);
      img.src = URL.createObjectURL(camera);
      figure.hidden = false;
    } else {
      figure.hidden = true;
    }
    aimCameras(detections.fov);
    drawPoints();
    drawBoxes();
    $("scene-hint").hidden = true;
    sceneEl.dataset.points = String(scene.cloud.length / 4);
    sceneEl.dataset.model = detections.model;
    sceneEl.dataset.modelName = detections.model_name;
    sceneEl.dataset.fov = detections.fov;
    sceneEl.dataset.boxesBehind = String(detections.detections.filter(d => d.box[0] < 0).length);
    sceneEl.dataset.state = "ready";
  } catch (e) {
    if (run !== detectionRun) return;
    showError(e.message);
    $("scene-hint").textContent = "No detection: " + e.message;
    $("scene-hint").hidden = false;
    sceneEl.dataset.state = "error";
  }
}

let listedFrames = [];

async function listFrames() {
  clearError();
  const root = $("root-path").value.trim();
  const params = new URLSearchParams({ root, split: $("root-split").value, limit: "1000" });
  if ($("root-set").value.trim()) params.set("set", $("root-set").value.trim());
  try {
    const answer = await api("GET", "/v1/frames?" + params);
    listedFrames = answer.frames;
    const select = $("frame-list");
    select.textContent = "";
    for (const f of answer.frames) {
      const option = document.createElement("option");
      option.value = f.id;
      option.textContent = f.id + (f.label ? "  (labelled)" : "");
      select.appendChild(option);
    }
    select.dataset.total = String(answer.total);
    $("frame-open").disabled = answer.frames.length === 0;
    $("track-play").disabled = answer.frames.length < 2;
    if (answer.frames.length) select.selectedIndex = 0;
  } catch (e) {
    showError(e.message);
  }
}

function openFrame() {
  const f = listedFrames.find(x => x.id === $("frame-list").value);
  if (f) detect({ kind: "frame", frame: f, root: $("root-path").value.trim(), split: $("root-split").value });
}

// Tracking: the listed frames from the picked one on, in order, as the frames of a stream of this page's own.
const tracking = { run: 0, trails: new Map() };  // trails: track id -> {label, points: [[x, y, z], ...]}

async function trackFrames() {
  const start = listedFrames.findIndex(x => x.id === $("frame-list").value);
  if (start < 0) return;
  const count = Math.max(2, Math.min(200, Math.round(Number($("track-count").value)) || 20));
  const frames = listedFrames.slice(start, start + count);
  const run = ++tracking.run;
  ++detectionRun;  // a detection still on its way is not drawn over the tracks
  tracking.trails = new Map();
  const stream = "viewer-" + Math.random().toString(36).slice(2, 10);
  const sceneEl = $("scene");
  sceneEl.dataset.state = "loading";
  sceneEl.dataset.tracking = "running";
  $("track-stop").disabled = false;
  clearError();
  $("camera-figure").hidden = true;  // the picture was of one frame, not of the stream
  try {
    for (let i = 0; i < frames.length && run === tracking.run; ++i) {
      const f = frames[i];
      // KITTI scans are 0.1 s apart: frame N at N / 10 s (its place in the list where the id is no number).
      const n = Number(f.id);
      const request = { path: f.cloud, timestamp: (Number.isFinite(n) ? n : i) / 10, fov: fieldOfView() };
      if (f.calib) request.calib_path = f.calib;
      if (pickedModel()) request.model = pickedModel();
      if ($("track-icp").checked) request.ego_motion = "icp";
      const [answer, points] = await Promise.all([
        api("POST", `/v1/streams/${stream}/frames`, { json: request }),
        api("POST", "/v1/points", { json: { path: f.cloud }, as: "arraybuffer" })]);
      if (run !== tracking.run) break;
      for (const d of answer.detections) {
        if (typeof d.track_id !== "number") continue;
        if (!tracking.trails.has(d.track_id)) tracking.trails.set(d.track_id, { label: d.label, points: [] });
        tracking.trails.get(d.track_id).points.push([d.box[0], d.box[1], d.box[2] - d.box[5] / 2 + 0.1]);
      }
      scene.cloud = new Float32Array(points);
      scene.detections = answer.detections;
      scene.groundTruth = [];
      showTimings(answer.timings_ms);
      aimCameras(answer.fov);
      drawPoints();
      drawBoxes();
      $("scene-hint").hidden = true;
      sceneEl.dataset.points = String(scene.cloud.length / 4);
      sceneEl.dataset.frame = f.id;
      sceneEl.dataset.trackFrames = String(i + 1);
      sceneEl.dataset.tracks = String(tracking.trails.size);
    }
    sceneEl.dataset.state = "ready";
  } catch (e) {
    showError(e.message);
    sceneEl.dataset.state = "error";
  } finally {
    if (run === tracking.run) {
      sceneEl.dataset.tracking = "done";
      $("track-stop").disabled = true;
    }
    api("DELETE", `/v1/streams/${stream}`).catch(() => {});  // the server drops it when idle anyway
  }
}

// The cameras aimed at what a detection covers: ahead of the sensor (fov=front), or around it (fov=full).
let aimedAt = "front";
function aimCameras(fov) {
  if (fov === aimedAt) return;
  aimedAt = fov;
  const around = fov === "full";
  scene.perspective.position.set(around ? -30 : -12, around ? -30 : 0, around ? 40 : 9);
  scene.orbit.target.set(around ? 0 : 14, 0, 0);
  scene.orthographic.position.set(around ? 0 : 25, 0, 100);
  scene.orthographic.zoom = around ? 0.6 : 1;  // the sectors reach 51.2 m every way
  scene.orthographic.updateProjectionMatrix();
  scene.pan.target.set(around ? 0 : 25, 0, 0);
  scene.orbit.update();
  scene.pan.update();
}

function toggleBev() {
  scene.bev = !scene.bev;
  scene.orbit.enabled = !scene.bev;
  scene.pan.enabled = scene.bev;
  $("bev-toggle").textContent = scene.bev ? "3D view" : "Bird's-eye view";
  $("scene").dataset.view = scene.bev ? "bev" : "3d";
  render();
}

// ---------------------------------------------------------------------------------------------------------------
// Jobs: the list, one job followed over its server-sent events, loss curves, eval tables, artifacts, new jobs

let followed = null;  // {id, abort}
let detailTimer = 0;

async function loadJobs() {
  try {
    const { jobs } = await api("GET", "/v1/jobs");
    const body = $("jobs-table").tBodies[0];
    body.textContent = "";
    for (const j of jobs.slice().reverse()) {
      const tr = body.insertRow();
      tr.dataset.job = String(j.id);
      tr.dataset.state = j.state;
      if (followed && followed.id === j.id) tr.className = "selected";
      for (const v of [j.id, j.kind, j.state, fmt((j.progress.fraction || 0) * 100, 0) + "%",
                       new Date(j.created_at * 1000).toLocaleString()])
        tr.insertCell().textContent = v;
      tr.addEventListener("click", () => followJob(j.id));
    }
  } catch (e) {
    showError(e.message);
  }
}

function progressText(p, state) {
  const parts = [];
  if (p.step_name) parts.push(`${p.step_name} (${p.step_index || 1} of ${p.step_count || 1})`);
  if (p.epoch !== undefined) parts.push(`epoch ${p.epoch}/${p.epochs}`);
  if (p.step !== undefined && p.steps !== undefined) parts.push(`step ${p.step}/${p.steps}`);
  if (p.loss && p.loss.total !== undefined) parts.push(`loss ${fmt(p.loss.total, 4)}`);
  if (p.frames !== undefined) parts.push(`frames ${p.frames_done}/${p.frames}`);
  if (p.samples_per_second !== undefined) parts.push(`${fmt(p.samples_per_second, 1)} samples/s`);
  if (p.eta_seconds !== undefined && state === "running") parts.push(`ETA ${Math.round(p.eta_seconds)} s`);
  return parts.join(" · ");
}

function showProgress(job) {
  const bar = $("job-progress");
  const fraction = job.progress.fraction || 0;
  bar.value = fraction;
  bar.dataset.fraction = String(fraction);
  bar.dataset.updates = String(Number(bar.dataset.updates) + 1);
  $("job-state").textContent = job.state;
  $("job-state").dataset.state = job.state;
  $("job-step").textContent = `${fmt(fraction * 100, 1)}%`;
  $("job-progress-text").textContent = progressText(job.progress, job.state);
  $("job-error").textContent = job.error || "";
  $("job-cancel").disabled = !(job.state === "queued" || job.state === "running");
  $("job-resume").disabled = !(job.state === "failed" || job.state === "cancelled" || job.state === "interrupted");
}

function drawLosses(history) {
  const canvas = $("loss-chart");
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  const series = [
    { key: "total", split: "train", colour: "#4da3ff", width: 2 },
    { key: "positive_cls", split: "train", colour: "#ff7b5a", width: 1 },
    { key: "negative_cls", split: "train", colour: "#ffc857", width: 1 },
    { key: "regression", split: "train", colour: "#9be564", width: 1 },
    { key: "direction", split: "train", colour: "#c08cff", width: 1 },
    { key: "total", split: "val", colour: "#ffffff", width: 2, dots: true },
  ];
  const train = history.filter(p => p.split === "train");
  $("loss-caption").textContent = history.length ?
    `Loss history: ${train.length} training points, ${history.length - train.length} validation points` :
    "Loss history: nothing logged yet";
  canvas.dataset.points = String(history.length);
  if (!history.length) return;
  // x: the order of the training points; a validation point sits at the last training point of its epoch.
  const xOf = new Map();
  train.forEach((p, i) => xOf.set(p, i));
  let lastTrainOfEpoch = new Map();
  train.forEach((p, i) => lastTrainOfEpoch.set(p.epoch, i));
  const x = p => (p.split === "train" ? xOf.get(p) : (lastTrainOfEpoch.get(p.epoch) ?? train.length - 1));
  const values = history.flatMap(p => series.filter(s => s.split === p.split && typeof p[s.key] === "number")
                                            .map(s => p[s.key]));
  const top = Math.max(...values, 1e-6) * 1.05;
  const left = 48, right = canvas.width - 10, up = 10, down = canvas.height - 24;
  const X = v => left + (right - left) * (train.length > 1 ? v / (train.length - 1) : 0.5);
  const Y = v => down - (down - up) * (v / top);
  g.strokeStyle = "#444"; g.fillStyle = "#aaa"; g.font = "11px sans-serif"; g.lineWidth = 1;
  for (let k = 0; k <= 4; ++k) {
    const v = top * k / 4;
    g.beginPath(); g.moveTo(left, Y(v)); g.lineTo(right, Y(v)); g.stroke();
    g.fillText(v.toFixed(3), 4, Y(v) + 4);
  }
  g.fillText("training steps logged →", left, canvas.height - 6);
  let legend = left + 150;
  for (const s of series) {
    const pts = history.filter(p => p.split === s.split && typeof p[s.key] === "number");
    g.strokeStyle = s.colour; g.fillStyle = s.colour; g.lineWidth = s.width;
    if (s.dots) {
      for (const p of pts) { g.beginPath(); g.arc(X(x(p)), Y(p[s.key]), 3, 0, 2 * Math.PI); g.fill(); }
    } else {
      g.beginPath();
      pts.forEach((p, i) => (i ? g.lineTo(X(x(p)), Y(p[s.key])) : g.moveTo(X(x(p)), Y(p[s.key]))));
      g.stroke();
    }
    const name = `${s.split} ${s.key}`;
    g.fillText(name, legend, canvas.height - 6);
    legend += g.measureText(name).width + 14;
  }
}

function evalTables(report) {
  const host = $("eval-tables");
  host.textContent = "";
  if (!report) return;
  for (const set of ["strict", "lenient"]) {
    if (!report[set]) continue;
    for (const [cls, t] of Object.entries(report[set])) {
      const table = document.createElement("table");
      table.className = "eval-table";
      table.dataset.set = set;
      table.dataset.class = cls;
      const thr = t.iou_thresholds || {};
      table.createCaption().textContent = `${cls}, ${set} IoU set (3D ${thr["3d"]}, BEV ${thr.bev}, 2D ${thr.bbox});` +
        ` ground truth easy / moderate / hard ${t.num_gt.easy} / ${t.num_gt.moderate} / ${t.num_gt.hard}` +
        (t.ceiling && ["easy", "moderate", "hard"].some((d) => t.ceiling[d].AP40 < 100)
          ? `; a perfect detector's AP40 on these counts ${["easy", "moderate", "hard"]
            .map((d) => t.ceiling[d].AP40.toFixed(2)).join(" / ")}` : "");
      const head = table.createTHead().insertRow();
      for (const h of ["metric", "easy AP11", "moderate AP11", "hard AP11", "easy AP40", "moderate AP40",
                       "hard AP40"]) {
        const th = document.createElement("th"); th.textContent = h; head.appendChild(th);
      }
      const body = table.createTBody();
      for (const metric of ["3d", "bev", "bbox", "aos"]) {
        if (!t[metric]) continue;
        const tr = body.insertRow();
        tr.dataset.metric = metric;
        tr.insertCell().textContent = metric;
        for (const ap of ["AP11", "AP40"])
          for (const d of ["easy", "moderate", "hard"]) tr.insertCell().textContent = fmt(t[metric][d][ap]);
      }
      if (!body.rows.length) {
        const cell = body.insertRow().insertCell();
        cell.colSpan = 7;
        cell.textContent = `not evaluated: no ${cls} detection (the KITTI devkit's rule)`;
      }
      host.appendChild(table);
    }
  }
  if (report.per_frame_iou) {
    const p = document.createElement("p");
    p.textContent = `Mean per-frame IoU of cars: ${fmt(report.per_frame_iou.mean, 3)} over ` +
                    `${report.per_frame_iou.num_cars} cars`;
    host.appendChild(p);
  }
}

async function showArtifacts(id) {
  const list = $("artifacts");
  list.textContent = "";
  try {
    const { artifacts } = await api("GET", `/v1/jobs/${id}/artifacts`);
    for (const a of artifacts) {
      const li = document.createElement("li");
      const link = document.createElement("a");
      link.textContent = `${a.name} (${a.bytes} bytes)`;
      // Fetched with the key, then offered as a download: a plain link could not carry the Bearer header.
      link.addEventListener("click", async () => {
        try {
          const blob = await api("GET", a.url, { as: "blob" });
          const url = URL.createObjectURL(blob);
          const save = document.createElement("a");
          save.href = url; save.download = a.name.split("/").pop();
          save.click();
          setTimeout(() => URL.revokeObjectURL(url), 10000);
        } catch (e) { showError(e.message); }
      });
      li.appendChild(link);
      list.appendChild(li);
    }
  } catch (e) {
    showError(e.message);
  }
}

async function refreshDetail(id) {
  try {
    const job = await api("GET", `/v1/jobs/${id}`);
    if (!followed || followed.id !== id) return;
    $("job-title").textContent = `Job ${job.id}: ${job.kind}`;
    showProgress(job);
    if (job.kind === "train") {
      $("loss-figure").hidden = false;
      drawLosses(job.loss_history || []);
    } else {
      $("loss-figure").hidden = true;
    }
    evalTables(job.kind === "eval" ? job.report : null);
    showArtifacts(id);
  } catch (e) {
    showError(e.message);
  }
}

// Server-sent events read through fetch(): EventSource cannot send the Authorization header.
async function streamEvents(id, signal, onEvent) {
  const res = await fetch(`/v1/jobs/${id}/events`, { headers: authHeaders(), signal });
  if (!res.ok) throw await failureOf(res);
  const reader = res.body.getReader();
  const decoder = new TextDecoder();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buffer += decoder.decode(value, { stream: true });
    let end;
    while ((end = buffer.indexOf("\n\n")) >= 0) {
      const block = buffer.slice(0, end);
      buffer = buffer.slice(end + 2);
      let event = "message", data = "";
      for (const line of block.split("\n")) {
        if (line.startsWith("event:")) event = line.slice(6).trim();
        else if (line.startsWith("data:")) data += line.slice(5).trim();
      }
      if (data) onEvent(event, JSON.parse(data));
    }
  }
}

function followJob(id) {
  if (followed) followed.abort.abort();
  const abort = new AbortController();
  followed = { id, abort };
  $("job-detail").dataset.job = String(id);
  $("job-hint").hidden = true;
  $("job-body").hidden = false;
  $("job-progress").dataset.updates = "0";
  for (const tr of $("jobs-table").tBodies[0].rows) tr.className = tr.dataset.job === String(id) ? "selected" : "";
  refreshDetail(id);
  let lastDetail = Date.now();
  streamEvents(id, abort.signal, (event, job) => {
    if (!followed || followed.id !== id) return;
    showProgress(job);
    $("job-detail").dataset.stream = event;
    // The loss history and artifacts are heavier: at most every 3 s while running, and once at the end.
    if (event === "end" || Date.now() - lastDetail > 3000) {
      lastDetail = Date.now();
      clearTimeout(detailTimer);
      detailTimer = setTimeout(() => refreshDetail(id), 0);
    }
    if (event === "end") loadJobs();
  }).catch(e => { if (e.name !== "AbortError") showError(e.message); });
}

async function submitJob(request) {
  clearError();
  try {
    const job = await api("POST", "/v1/jobs", { json: request });
    await loadJobs();
    followJob(job.id);
  } catch (e) {
    showError(e.message);
  }
}

function trainRequest(form) {
  const f = new FormData(form);
  const data = f.get("source") === "synthkitti"
    ? [{ synthkitti: { frames: Number(f.get("frames")), seed: Number(f.get("seed")) } }]
    : [{ root: f.get("root"), split: f.get("split") }];
  return { kind: "train", config: f.get("config"), data, epochs: Number(f.get("epochs")) };
}

function evalRequest(form) {
  const f = new FormData(form);
  const request = { kind: "eval", data: { root: f.get("root"), split: f.get("split") },
                    first_stage_only: f.get("first_stage_only") === "on" };
  const ref = String(f.get("model_ref") || "").trim();
  if (f.get("model_kind") === "job") request.model = { job: Number(ref) };
  if (f.get("model_kind") === "name") request.model = { name: ref };
  if (f.get("model_kind") === "served_name") request.model = { served: ref };
  return request;
}

// ---------------------------------------------------------------------------------------------------------------

function showView(name) {
  for (const v of ["detect", "jobs"]) {
    $("view-" + v).hidden = v !== name;
    $("tab-" + v).classList.toggle("active", v === name);
  }
  if (name === "jobs") loadJobs();
  else resize();
}

// The served models in the picker (the default first chosen); the line beside it names the picked one's config,
// checksum and classes, each in the colour its boxes are drawn in.
let servedModels = [];

function describeModel() {
  const line = $("model-line");
  line.textContent = "";
  const m = servedModels.find(x => x.name === pickedModel());
  if (!m) return;
  line.append(`${m.config_name} (${m.checksum.slice(0, 12)}): `);
  m.classes.forEach((c, i) => {
    const span = document.createElement("span");
    span.className = "class-key";
    span.dataset.class = c;
    span.style.color = "#" + (CLASS_COLOURS[c] || 0xffffff).toString(16).padStart(6, "0");
    span.textContent = c;
    if (i) line.append(", ");
    line.append(span);
  });
}

async function showModel() {
  const pick = $("model-pick");
  try {
    const answer = await api("GET", "/v1/models");
    servedModels = answer.models;
    const keep = pickedModel();
    pick.textContent = "";
    for (const m of servedModels) {
      const option = document.createElement("option");
      option.value = m.name;
      option.textContent = m.name + (m.default ? " (default)" : "");
      pick.append(option);
    }
    pick.value = servedModels.some(m => m.name === keep) ? keep : (answer.default || "");
    describeModel();
  } catch (e) {
    $("model-line").textContent = e.status === 401 ? "the server needs an API key" : "model: " + e.message;
  }
}

function main() {
  $("key-form").addEventListener("submit", e => e.preventDefault());  // Enter keeps the page
  const key = $("api-key");
  key.value = sessionStorage.getItem(KEY_STORE) || "";
  key.addEventListener("change", () => {
    if (key.value) sessionStorage.setItem(KEY_STORE, key.value);
    else sessionStorage.removeItem(KEY_STORE);
    showModel();
  });
  for (const tab of document.querySelectorAll(".tab")) tab.addEventListener("click", () => showView(tab.dataset.view));
  initScene();
  $("cloud-file").addEventListener("change", e => {
    if (e.target.files.length) detect({ kind: "upload", file: e.target.files[0] });
  });
  $("root-list").addEventListener("click", listFrames);
  $("frame-open").addEventListener("click", openFrame);
  $("frame-list").addEventListener("dblclick", openFrame);
  $("track-play").addEventListener("click", trackFrames);
  $("track-stop").addEventListener("click", () => {
    ++tracking.run;
    $("scene").dataset.tracking = "stopped";
    $("track-stop").disabled = true;
  });
  $("colour-by").addEventListener("change", () => { drawPoints(); render(); });
  $("point-size").addEventListener("input", () => {
    if (scene.points) scene.points.material.size = Number($("point-size").value);
    render();
  });
  $("score-min").addEventListener("input", () => {
    $("score-min-value").textContent = Number($("score-min").value).toFixed(2);
    drawBoxes();
  });
  $("show-truth").addEventListener("change", drawBoxes);
  $("first-stage").addEventListener("change", () => { if (lastSource) detect(lastSource); });
  $("fov-full").addEventListener("change", () => { if (lastSource) detect(lastSource); });
  $("model-pick").addEventListener("change", () => { describeModel(); if (lastSource) detect(lastSource); });
  $("bev-toggle").addEventListener("click", toggleBev);
  $("jobs-refresh").addEventListener("click", loadJobs);
  $("job-cancel").addEventListener("click", async () => {
    try { await api("DELETE", `/v1/jobs/${followed.id}`); } catch (e) { showError(e.message); }
  });
  $("job-resume").addEventListener("click", async () => {
    try { await api("POST", `/v1/jobs/${followed.id}/resume`, { body: "" }); followJob(followed.id); }
    catch (e) { showError(e.message); }
  });
  $("train-form").addEventListener("submit", e => { e.preventDefault(); submitJob(trainRequest(e.target)); });
  $("eval-form").addEventListener("submit", e => { e.preventDefault(); submitJob(evalRequest(e.target)); });
  if (location.hash === "#jobs") showView("jobs");
  showModel();
  document.body.dataset.ready = "true";
}

main();
