// The web viewer in a real browser (Debian's chromium through playwright-core), against the real server:
// an uploaded scan is drawn with exactly the API's detections, the canvas is not blank, the score slider, the
// first-stage toggle and the bird's-eye view work, a frame under a data root shows its ground truth and camera
// picture, a bad file shows the server's error, and on the jobs view a train job's progress arrives over its event
// stream and an eval job's AP tables match its report. No console errors, no request to another origin.
// VOXELD_SCREENSHOT_DIR keeps the screenshots (the README's come from here).
import { chromium } from "playwright-core";
import { execFileSync } from "node:child_process";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { browserOrSkip, source, startServer, voxeldBinary } from "./server.mjs";

const binary = voxeldBinary;
const browserPath = browserOrSkip();
const tmp = fs.mkdtempSync(path.join(os.tmpdir(), "voxeld-viewer-"));
const shots = process.env.VOXELD_SCREENSHOT_DIR || tmp;
fs.mkdirSync(shots, { recursive: true });
// The real frame the issue names when ../shared has it; a SynthKITTI frame otherwise (said so in the output).
const shared = path.join(source, "..", "shared", "kitti");
const realScan = path.join(shared, "training", "velodyne", "000008.bin");
const data = path.join(tmp, "data");
// 10 frames: ImageSets/val.txt holds frames 4 and 9.
execFileSync(binary, ["simulate", "--out", data, "--frames", "10", "--seed", "3"], { stdio: "ignore" });
const upload = fs.existsSync(realScan) ? realScan : path.join(data, "training", "velodyne", "000001.bin");
if (upload !== realScan) console.log(`note: ${realScan} absent (see ../shared); uploading a SynthKITTI frame instead`);
const K = "viewer-key";
const roots = ["--data-root", data];
if (fs.existsSync(shared)) roots.push("--data-root", shared);
// Consecutive real scans for tracking when ../shared has them (every third scan of one drive), SynthKITTI otherwise.
const drive = path.join(source, "..", "shared", "kitti_drive0005");
if (fs.existsSync(drive)) roots.push("--data-root", drive);
// Two models: the car model (the default) and the three-class one, picked in the page's header.
const zoo = path.join(source, "model", "zoo");
const models = ["--model", path.join(zoo, "cpu_real_roi.ckpt"),
                "--model", "three_class=" + path.join(zoo, "cpu_three_class_roi.ckpt")];
const server = await startServer(binary, ["--state-dir", path.join(tmp, "state"), "--api-key", K, ...roots,
                                          ...models]);
const browser = await chromium.launch({ executablePath: browserPath,
                                        args: ["--no-sandbox", "--enable-unsafe-swiftshader"] });
const failures = [];
const check = (ok, what) => { if (!ok) failures.push(what); };

async function apiDetect(body, query = "") {
  const res = await fetch(server.url + "/v1/detect" + query,
                          { method: "POST", headers: { "Content-Type": "application/octet-stream" }, body });
  return { status: res.status, json: await res.json() };
}

// Distinct colours (5 bits a channel) of the WebGL canvas, read back in the page.
const distinctColours = page => page.evaluate(() => {
  const gl = document.querySelector("#scene canvas");
  const c = document.createElement("canvas");
  c.width = gl.width; c.height = gl.height;
  const g = c.getContext("2d");
  g.drawImage(gl, 0, 0);
  const px = g.getImageData(0, 0, c.width, c.height).data;
  const seen = new Set();
  for (let i = 0; i < px.length; i += 4) seen.add(((px[i] >> 3) << 10) | ((px[i + 1] >> 3) << 5) | (px[i + 2] >> 3));
  return seen.size;
});

const drawnScores = page => page.$$eval("#drawn-boxes li", lis => lis.map(li => Number(li.dataset.score)));

function sameScores(drawn, api, what) {
  const expected = api.map(d => d.score);
  if (drawn.length !== expected.length) {
    failures.push(`${what}: ${drawn.length} boxes drawn, the API answers ${expected.length}`);
    return;
  }
  for (let i = 0; i < drawn.length; ++i)
    if (Math.abs(drawn[i] - expected[i]) > 1e-6) failures.push(`${what}: box ${i} score ${drawn[i]} != ${expected[i]}`);
}

async function waitState(page, state) {
  await page.waitForSelector(`#scene[data-state=${state}]`, { timeout: 60000 });
}

try {
  const context = await browser.newContext({ viewport: { width: 1400, height: 820 } });
  const page = await context.newPage();
  const consoleErrors = [], foreign = [];
  page.on("console", m => { if (m.type() === "error") consoleErrors.push(m.text()); });
  page.on("pageerror", e => consoleErrors.push(e.message));
  page.on("request", r => { if (!r.url().startsWith(server.url + "/") && !r.url().startsWith("blob:")) foreign.push(r.url()); });

  // "/" leads to the viewer.
  await page.goto(server.url + "/");
  check(page.url() === server.url + "/viewer", `/ led to ${page.url()}`);
  await page.waitForSelector("body[data-ready=true]", { timeout: 20000 });
  await page.fill("#api-key", K);
  await page.dispatchEvent("#api-key", "change");
  check(await page.evaluate(() => sessionStorage.getItem("voxeld-api-key")) === "viewer-key",
        "the API key is not in sessionStorage");
  check(await page.evaluate(() => localStorage.length) === 0, "something was written to localStorage");

  // Upload: the drawn boxes are the API's detections.
  await page.setInputFiles("#cloud-file", upload);
  await waitState(page, "ready");
  const api = await apiDetect(fs.readFileSync(upload));
  check(api.status === 200, `API detect answered ${api.status}`);
  sameScores(await drawnScores(page), api.json.detections, "upload");
  check(Number(await page.getAttribute("#scene", "data-points")) === fs.statSync(upload).size / 16,
        "the drawn cloud does not have the file's point count");
  const colours = await distinctColours(page);
  check(colours >= 40, `the canvas shows only ${colours} distinct colours`);
  const timings = await page.$$eval("#timing-table td", tds => tds.map(t => t.textContent));
  check(timings.includes("roi_head") && timings.includes("total"), "no per-stage timings shown");
  await page.screenshot({ path: path.join(shots, "viewer-detection.png") });

  // The score slider filters in the page.
  await page.$eval("#score-min", el => { el.value = "0.5"; el.dispatchEvent(new Event("input")); });
  sameScores(await drawnScores(page), api.json.detections.filter(d => d.score >= 0.5), "score >= 0.5");
  await page.$eval("#score-min", el => { el.value = "0"; el.dispatchEvent(new Event("input")); });

  // The bird's-eye view.
  await page.click("#bev-toggle");
  check(await page.getAttribute("#scene", "data-view") === "bev", "the bird's-eye view did not switch");
  const bevColours = await distinctColours(page);
  check(bevColours >= 20, `the bird's-eye view shows only ${bevColours} distinct colours`);
  await page.screenshot({ path: path.join(shots, "viewer-bev.png") });
  await page.click("#bev-toggle");

  // First stage only: the dense head's own boxes, as the API answers them.
  await page.check("#first-stage");
  await page.waitForFunction(() => document.querySelector("#scene").dataset.state === "loading" ||
                                   document.querySelector("#scene").dataset.state === "ready");
  await waitState(page, "ready");
  const firstStage = await apiDetect(fs.readFileSync(upload), "?first_stage_only=true");
  sameScores(await drawnScores(page), firstStage.json.detections, "first stage only");
  await page.uncheck("#first-stage");
  await waitState(page, "ready");

  // All around the sensor (fov=full): the boxes the API answers for the whole scan.
  await page.check("#fov-full");
  await page.waitForFunction(() => document.querySelector("#scene").dataset.fov === "full", null, { timeout: 60000 });
  await waitState(page, "ready");
  const all = await apiDetect(fs.readFileSync(upload), "?fov=full");
  sameScores(await drawnScores(page), all.json.detections, "fov=full");
  await page.click("#bev-toggle");  // seen from above: the boxes all around
  await page.screenshot({ path: path.join(shots, "viewer-fov-full.png") });
  await page.click("#bev-toggle");
  await page.uncheck("#fov-full");
  await page.waitForFunction(() => document.querySelector("#scene").dataset.fov === "front", null, { timeout: 60000 });
  await waitState(page, "ready");

  // The model picker: both served models, the default picked; the three-class model's boxes are the API's for it,
  // and the header names its classes in their box colours.
  const picks = await page.$$eval("#model-pick option", os => os.map(o => o.value));
  check(picks.join(",") === "cpu_real_roi,three_class", `the model picker lists ${picks.join(",")}`);
  check(await page.inputValue("#model-pick") === "cpu_real_roi", "the default model is not the one picked");
  await page.selectOption("#model-pick", "three_class");
  await page.waitForFunction(() => document.querySelector("#scene").dataset.modelName === "three_class", null,
                             { timeout: 60000 });
  await waitState(page, "ready");
  const three = await apiDetect(fs.readFileSync(upload), "?model=three_class");
  check(three.json.model_name === "three_class", "the API's ?model=three_class answered another model");
  sameScores(await drawnScores(page), three.json.detections, "the three-class model");
  const keys = await page.$$eval("#model-line .class-key", ks => ks.map(k => k.dataset.class + "=" + k.style.color));
  check(keys.length === 3 && keys[1].startsWith("Pedestrian=") && keys[2].startsWith("Cyclist="),
        `the header's class key is ${keys.join(" ")}`);
  await page.screenshot({ path: path.join(shots, "viewer-three-class.png") });
  await page.selectOption("#model-pick", "cpu_real_roi");
  await page.waitForFunction(() => document.querySelector("#scene").dataset.modelName === "cpu_real_roi", null,
                             { timeout: 60000 });
  await waitState(page, "ready");

  // A frame under a data root: its ground truth and the camera picture.
  await page.click("#root-box summary");
  await page.fill("#root-path", data);
  await page.click("#root-list");
  await page.waitForSelector("#frame-list option", { timeout: 20000 });
  const listed = await page.$$eval("#frame-list option", o => o.length);
  check(listed === 10, `${listed} frames listed, the SynthKITTI root has 10`);
  await page.selectOption("#frame-list", "000002");
  await page.click("#frame-open");
  await page.waitForFunction(() => document.querySelector("#scene").dataset.state === "ready" &&
                                   document.querySelector("#camera-figure").hidden === false, null, { timeout: 60000 });
  const labels = fs.readFileSync(path.join(data, "training", "label_2", "000002.txt"), "utf8").trim().split("\n")
    .filter(l => l && !l.startsWith("DontCare")).length;
  check(Number(await page.getAttribute("#scene", "data-truth-boxes")) === labels,
        `ground truth: ${await page.getAttribute("#scene", "data-truth-boxes")} boxes drawn, the label has ${labels}`);
  check(await page.$eval("#camera-image", img => img.complete && img.naturalWidth > 100), "no camera picture");
  await page.screenshot({ path: path.join(shots, "viewer-frame.png") });

  // Tracking: frames from the picked one on through a stream of the page's own; ids, trails and arrows drawn.
  const trackRoot = fs.existsSync(drive) ? drive : data;
  if (trackRoot === data) console.log(`note: ${drive} absent (see ../shared); tracking SynthKITTI frames instead`);
  await page.fill("#root-path", trackRoot);
  await page.click("#root-list");
  await page.waitForFunction(root => document.querySelector("#frame-list option") &&
                                     document.querySelector("#root-path").value === root, trackRoot, { timeout: 20000 });
  await page.waitForTimeout(200);
  const firstTracked = await page.$eval("#frame-list option", o => o.value);
  await page.selectOption("#frame-list", firstTracked);
  await page.fill("#track-count", "12");
  await page.click("#track-play");
  await page.waitForFunction(() => document.querySelector("#scene").dataset.tracking === "done", null,
                             { timeout: 120000 });
  const tracked = await page.$eval("#scene", el => ({ ...el.dataset }));
  check(tracked.state === "ready", `tracking ended in state ${tracked.state}`);
  check(Number(tracked.trackFrames) === 12, `${tracked.trackFrames} frames tracked of 12`);
  check(Number(tracked.tracks) > 0, "no track drawn");
  if (trackRoot === drive) {
    check(Number(tracked.trails) > 0, "no trail drawn over 12 real scans");
    check(Number(tracked.arrows) > 0, "no velocity arrow drawn over 12 real scans");
  }
  const trackLabels = await page.$$eval("#det-table tbody tr", rows => rows.length);
  check(trackLabels > 0, "no detections listed while tracking");
  check(await page.$$eval("#det-table tbody tr", rows => rows.some(r => r.cells[0].textContent.startsWith("#"))),
        "no track id listed beside the detections");
  const streamsLeft = await (await fetch(server.url + "/v1/streams")).json();
  check(streamsLeft.streams.length === 0, `${streamsLeft.streams.length} streams left on the server after tracking`);
  await page.click("#bev-toggle");
  await page.screenshot({ path: path.join(shots, "viewer-tracks.png") });
  await page.click("#bev-toggle");

  // Up to here nothing may have gone wrong in the page; the deliberate failures below log their 4xx answers.
  failures.push(...consoleErrors.splice(0).map(e => `console error: ${e}`));

  // A bad file: the server's error message in the page, not a blank canvas.
  const bad = path.join(tmp, "broken.bin");
  fs.writeFileSync(bad, Buffer.from("not a point cloud"));
  await page.setInputFiles("#cloud-file", bad);
  await waitState(page, "error");
  const form = new FormData();
  form.append("cloud", new Blob([fs.readFileSync(bad)]), "broken.bin");
  const refused = await fetch(server.url + "/v1/detect", { method: "POST", body: form });
  const apiError = { status: refused.status, json: await refused.json() };
  const shown = await page.textContent("#error");
  check(apiError.status === 400 && shown.includes(apiError.json.error.message),
        `error shown '${shown}', the API says ${apiError.status} '${apiError.json.error.message}'`);
  check(await page.isVisible("#scene-hint"), "the error is not shown over the canvas");

  // Jobs: a train job started from the form, followed live over its event stream.
  await page.click("#tab-jobs");
  await page.fill("#train-form input[name=frames]", "8");
  await page.fill("#train-form input[name=epochs]", "2");
  await page.click("#train-form button[type=submit]");
  await page.waitForFunction(() => document.querySelector("#job-detail").dataset.job !== "", null, { timeout: 20000 });
  const trainId = Number(await page.getAttribute("#job-detail", "data-job"));
  const fractions = new Set();
  for (let i = 0; i < 1200; ++i) {
    fractions.add(await page.getAttribute("#job-progress", "data-fraction"));
    const state = await page.getAttribute("#job-state", "data-state");
    if (["succeeded", "failed", "cancelled", "interrupted"].includes(state)) break;
    await page.waitForTimeout(100);
  }
  const trainState = await page.getAttribute("#job-state", "data-state");
  check(trainState === "succeeded", `the train job shows '${trainState}'`);
  const updates = Number(await page.getAttribute("#job-progress", "data-updates"));
  check(updates >= 3, `only ${updates} progress updates arrived over the event stream`);
  check(fractions.size >= 3, `the progress bar took only ${fractions.size} values: ${[...fractions].join(", ")}`);
  check(await page.getAttribute("#job-detail", "data-stream") === "end", "the event stream did not end");
  await page.waitForFunction(() => Number(document.querySelector("#loss-chart").dataset.points) > 0, null,
                             { timeout: 20000 });
  // The artifact list is fetched after the job's detail: wait for it rather than read it at once.
  await page.waitForFunction(() => [...document.querySelectorAll("#artifacts li")]
                                     .some(li => li.textContent.startsWith("train/latest.ckpt")), null,
                             { timeout: 20000 }).catch(() => {});
  const artifacts = await page.$$eval("#artifacts li", l => l.map(x => x.textContent));
  check(artifacts.some(a => a.startsWith("train/latest.ckpt")), `artifacts listed: ${artifacts.join("; ")}`);
  await page.screenshot({ path: path.join(shots, "viewer-train-job.png") });

  // An eval job of the served model (the 8-frame train job's checkpoint finds next to nothing): the page's AP
  // tables are the report's.
  await page.selectOption("#eval-form select[name=model_kind]", "served");
  await page.fill("#eval-form input[name=root]", data);
  await page.fill("#eval-form input[name=split]", "val");
  await page.uncheck("#eval-form input[name=first_stage_only]");
  await page.click("#eval-form button[type=submit]");
  await page.waitForFunction(id => document.querySelector("#job-detail").dataset.job !== String(id) &&
                                   document.querySelector("#job-state").dataset.state === "succeeded" &&
                                   document.querySelector(".eval-table"), trainId, { timeout: 120000 });
  const evalId = Number(await page.getAttribute("#job-detail", "data-job"));
  const report = (await (await fetch(`${server.url}/v1/jobs/${evalId}`)).json()).report;
  const cell = await page.$eval('.eval-table[data-set=strict][data-class=Car] tr[data-metric="3d"]',
                                tr => tr.cells[5].textContent);
  check(cell === report.strict.Car["3d"].moderate.AP40.toFixed(2),
        `Car 3D moderate AP40 shown ${cell}, the report says ${report.strict.Car["3d"].moderate.AP40}`);
  await page.screenshot({ path: path.join(shots, "viewer-eval-job.png"), fullPage: true });

  // A job the server refuses: its message in the page.
  await page.fill("#eval-form input[name=root]", "/nowhere");
  await page.click("#eval-form button[type=submit]");
  await page.waitForSelector("#error:not([hidden])", { timeout: 20000 });
  check((await page.textContent("#error")).includes("outside the server's data roots"),
        `refused job shows '${await page.textContent("#error")}'`);

  // The browser logs each refused request; anything else is an error of the page.
  const expected = /^Failed to load resource: the server responded with a status of (400|403)/;
  failures.push(...consoleErrors.filter(e => !expected.test(e)).map(e => `console error: ${e}`));
  failures.push(...foreign.map(u => `request to another origin: ${u}`));
  if (!failures.length) {
    console.log(`viewer: ${api.json.detections.length} boxes drawn as the API answers (${colours} colours), ` +
                `first stage ${firstStage.json.detections.length}, ground truth ${labels} boxes, train job ${trainId} ` +
                `${updates} live updates, eval job ${evalId} tables as its report; screenshots in ${shots}`);
  }
} finally {
  await browser.close();
  await server.stop();
}
fs.rmSync(tmp, { recursive: true, force: true });
if (failures.length) {
  console.error("viewer:\n  " + failures.join("\n  "));
  process.exit(1);
}
