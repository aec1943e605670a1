// Starts the real voxeld server on a free loopback port and stops it again.
import { spawn } from "node:child_process";
import fs from "node:fs";
import path from "node:path";
import { fileURLToPath } from "node:url";

// The checkout, the voxeld binary under test, and Debian's chromium (exit 77, ctest's skip, when it is absent).
export const source = path.join(path.dirname(fileURLToPath(import.meta.url)), "..", "..");
export const voxeldBinary = process.env.VOXELD_BINARY || path.join(source, "build", "release", "server", "voxeld");
export function browserOrSkip() {
  const browser = process.env.CHROMIUM || "/usr/bin/chromium";
  if (!fs.existsSync(browser)) {
    console.log(`SKIP: no browser at ${browser} (scripts/install-deps.sh --with-test-tools installs chromium)`);
    process.exit(77);
  }
  return browser;
}

// wrap: a command the server runs under (["prlimit", "--fsize=N", "--"]: a file-size limit, a full disk as files see it).
export async function startServer(binary, args, { waitReady = true, wrap = [] } = {}) {
  const command = [...wrap, binary, "serve", "--port", "0", ...args];
  const child = spawn(command[0], command.slice(1), { stdio: ["ignore", "pipe", "pipe"] });
  let output = "";
  const port = await new Promise((resolve, reject) => {
    const timer = setTimeout(() => reject(new Error("server did not start: " + output)), 60000);
    const onData = chunk => {
      output += chunk;
      const m = output.match(/listening on http:\/\/127\.0\.0\.1:(\d+)/);
      if (m) { clearTimeout(timer); resolve(Number(m[1])); }
    };
    child.stdout.on("data", onData);
    child.stderr.on("data", onData);
    child.on("exit", code => reject(new Error(`server exited with ${code}: ${output}`)));
  });
  const url = `http://127.0.0.1:${port}`;
  if (waitReady) {
    for (let i = 0; i < 600; ++i) {
      try { if ((await fetch(url + "/ready")).status === 200) break; } catch (e) { /* starting */ }
      await new Promise(r => setTimeout(r, 100));
    }
  }
  return {
    url, child,
    stop: () => new Promise(resolve => { child.once("exit", resolve); child.kill("SIGTERM"); }),
  };
}
