// docker/kubernetes.yaml against Kubernetes' own OpenAPI schemas (kubernetes-models validates each object as the API
// server would: types, required fields, unknown fields), then what the deployment needs of it: N > 1 replicas
// sharing the PostgreSQL store (from the Secret) and one ReadWriteMany state volume, probes on /health and /ready,
// a replica id per pod, every flag the containers pass one that `voxeld serve` or `voxeld train` accepts, and a
// training Job with c10d's environment.
//   node kubernetes.mjs [VOXELD_BINARY]   (default: $VOXELD_BINARY)
import { readFileSync } from "node:fs";
import { execFileSync } from "node:child_process";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { parseAllDocuments } from "yaml";
import { Secret, Service, PersistentVolumeClaim } from "kubernetes-models/v1";
import { Deployment, StatefulSet } from "kubernetes-models/apps/v1";
import { Job } from "kubernetes-models/batch/v1";

const here = path.dirname(fileURLToPath(import.meta.url));
const manifest = path.join(here, "..", "..", "docker", "kubernetes.yaml");
const voxeld = process.argv[2] ?? process.env.VOXELD_BINARY;
const models = { Secret, Service, PersistentVolumeClaim, Deployment, StatefulSet, Job };
const failures = [];
const check = (ok, what) => { if (!ok) failures.push(what); };

const docs = parseAllDocuments(readFileSync(manifest, "utf8"));
const objects = [];
for (const doc of docs) {
  if (doc.errors.length) { failures.push(`YAML: ${doc.errors[0].message}`); continue; }
  const obj = doc.toJS();
  const Model = models[obj.kind];
  if (!Model) { failures.push(`${obj.kind}: not a kind this check knows`); continue; }
  try {
    new Model(obj).validate();
  } catch (e) {
    failures.push(`${obj.kind} ${obj.metadata?.name}: ${e.message}`);
  }
  objects.push(obj);
}
const find = (kind, name) => objects.find((o) => o.kind === kind && o.metadata.name === name);

// The flags a subcommand accepts, from its --help (so a renamed flag fails here, not in a cluster).
const flags = (sub) => new Set(execFileSync(voxeld, [sub, "--help"], { encoding: "utf8" }).match(/--[a-z][a-z0-9-]*/g));
const passes = (args, sub) => {
  const known = flags(sub);
  for (const a of args.filter((x) => x.startsWith("--"))) check(known.has(a), `${sub}: ${a} is no flag of voxeld ${sub}`);
};

const deployment = find("Deployment", "voxeld");
check(deployment, "a Deployment named voxeld");
if (deployment) {
  check(deployment.spec.replicas >= 2, "the Deployment runs two replicas or more");
  const pod = deployment.spec.template.spec;
  const c = pod.containers[0];
  check(c.args[0] === "serve", "the replicas run voxeld serve");
  passes(c.args.slice(1), "serve");
  const env = Object.fromEntries(c.env.map((e) => [e.name, e]));
  check(env.VOXELD_JOBS_DB?.valueFrom?.secretKeyRef?.name === "voxeld", "the store's URL from the Secret");
  check(env.VOXELD_REPLICA_ID?.valueFrom?.fieldRef?.fieldPath === "metadata.name", "each pod its own replica id");
  check(c.livenessProbe?.httpGet?.path === "/health", "liveness on /health");
  check(c.readinessProbe?.httpGet?.path === "/ready", "readiness on /ready");
  const stateDir = c.args[c.args.indexOf("--state-dir") + 1];
  const mount = c.volumeMounts.find((m) => m.mountPath === stateDir);
  check(mount, "the state directory is a mounted volume");
  const volume = mount && pod.volumes.find((v) => v.name === mount.name);
  const claim = volume && find("PersistentVolumeClaim", volume.persistentVolumeClaim.claimName);
  check(claim?.spec.accessModes.includes("ReadWriteMany"), "the state volume is shared (ReadWriteMany)");
  check(pod.terminationGracePeriodSeconds >= 30, "a grace period for jobs to checkpoint");
}
const secret = find("Secret", "voxeld");
check(secret?.stringData?.["jobs-db"]?.startsWith("postgresql://"), "the Secret's jobs-db is a PostgreSQL URL");
check(find("StatefulSet", "voxeld-postgres") && find("Service", "voxeld-postgres"), "PostgreSQL and its Service");
check(find("Service", "voxeld"), "a Service in front of the replicas");

const job = find("Job", "voxeld-train");
check(job, "a training Job");
if (job) {
  const c = job.spec.template.spec.containers[0];
  check(c.args[0] === "train", "the Job runs voxeld train");
  passes(c.args.slice(1), "train");
  const env = Object.fromEntries(c.env.map((e) => [e.name, e]));
  for (const name of ["WORLD_SIZE", "RANK", "MASTER_ADDR", "MASTER_PORT"]) check(env[name], `the Job sets ${name}`);
  check(Number(env.WORLD_SIZE?.value) === job.spec.completions && job.spec.completionMode === "Indexed",
        "one indexed pod a rank");
  check(env.MASTER_ADDR?.value.startsWith(`${job.metadata.name}-0.${job.spec.template.spec.subdomain}`),
        "MASTER_ADDR names rank 0's pod through the Job's subdomain");
  check(find("Service", job.spec.template.spec.subdomain)?.spec.clusterIP === "None", "a headless Service for ranks");
}

if (failures.length) {
  console.error(`kubernetes: ${failures.length} problem(s) in docker/kubernetes.yaml:\n  ${failures.join("\n  ")}`);
  process.exit(1);
}
console.log(`kubernetes: ${objects.length} objects valid against Kubernetes' schemas; the deployment's checks hold`);
