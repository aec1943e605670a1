// The docs page in a real browser (Debian's chromium through playwright-core): it loads the contract from the
// server, lists every operation of openapi.yaml, opens one to show its responses, and raises no page errors.
import { chromium } from "playwright-core";
import SwaggerParser from "@apidevtools/swagger-parser";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { browserOrSkip, source, startServer, voxeldBinary } from "./server.mjs";

const binary = voxeldBinary;
const browserPath = browserOrSkip();
const spec = await SwaggerParser.parse(path.join(source, "openapi", "openapi.yaml"));
const tmp = fs.mkdtempSync(path.join(os.tmpdir(), "voxeld-docs-"));
const server = await startServer(binary, ["--state-dir", tmp], { waitReady: false });
const browser = await chromium.launch({ executablePath: browserPath, args: ["--no-sandbox"] });
const failures = [];
try {
  const page = await browser.newPage();
  const errors = [];
  page.on("pageerror", e => errors.push(e.message));
  await page.goto(server.url + "/docs");
  await page.waitForSelector("body[data-ready=true]", { timeout: 20000 });
  const title = await page.textContent("#title");
  if (!title.includes(spec.info.version)) failures.push(`title '${title}' lacks version ${spec.info.version}`);
  let operations = 0;
  for (const [p, item] of Object.entries(spec.paths)) {
    for (const method of ["get", "post", "delete"]) {
      if (!item[method]) continue;
      ++operations;
      const n = await page.locator(`details.op[data-method="${method}"][data-path="${p}"]`).count();
      if (n !== 1) failures.push(`${method.toUpperCase()} ${p}: shown ${n} times`);
    }
  }
  const op = page.locator('details.op[data-method="post"][data-path="/v1/detect"]');
  await op.locator("summary").click();
  const statuses = await op.locator("table.responses td code").allTextContents();
  for (const code of Object.keys(spec.paths["/v1/detect"].post.responses))
    if (!statuses.includes(code)) failures.push(`POST /v1/detect: status ${code} not listed when opened`);
  if (!(await op.locator("table.responses").isVisible())) failures.push("opened operation shows no responses");
  const out = process.env.VOXELD_SCREENSHOT || path.join(tmp, "docs.png");
  await page.screenshot({ path: out, fullPage: false });
  failures.push(...errors.map(e => `page error: ${e}`));
  if (!failures.length) console.log(`docs page: ${operations} operations listed, POST /v1/detect opens with ` +
                                    `${statuses.length} statuses; screenshot ${out}`);
} finally {
  await browser.close();
  await server.stop();
}
if (failures.length) {
  console.error("docs page:\n  " + failures.join("\n  "));
  process.exit(1);
}
