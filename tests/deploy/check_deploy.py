#!/usr/bin/python3
"""Checks the container and deployment files against the real build (no Docker engine here).

- Dockerfile: the only scripts it runs are scripts CI runs itself; it runs as a non-root user,
  has a HEALTHCHECK through `hitpr health`, exposes the server's real default ports, its data
  VOLUME is HITPR_DATA_DIR, and every HITPR_* variable it sets is a real option.
- The runtime package list (scripts/install-deps.sh --list-runtime) covers every shared
  library the installed binaries load directly (readelf NEEDED -> file -> Debian package).
- deploy/docker-compose.yml and deploy/k8s/*.yaml parse as YAML; ports, paths, env names and
  config keys are ones the server really uses; probes use `hitpr health`; the StatefulSet has
  a PersistentVolumeClaim, resource requests/limits; the GPU variant asks for a GPU.
Usage: check_deploy.py SOURCE_DIR BUILD_DIR
"""
import os
import re
import subprocess
import sys

import yaml

SRC, BUILD = sys.argv[1], sys.argv[2]
errors = []


def fail(msg):
    errors.append(msg)


def read(p):
    with open(os.path.join(SRC, p)) as f:
        return f.read()


# ---- the server's real options, from its own --help --------------------------------------
help_text = subprocess.run([os.path.join(BUILD, "bin", "hitpr-server"), "--help"], capture_output=True,
                           text=True, check=True).stdout
options = {}  # key -> default
for m in re.finditer(r"--([a-z0-9-]+) TEXT .*?\[env (HITPR_[A-Z0-9_]+), default ([^\]]*)\]", help_text):
    options[m.group(1).replace("-", "_")] = m.group(3)
if len(options) < 20:
    fail(f"could not read the server options from --help ({len(options)} found)")
server_env = {"HITPR_" + k.upper() for k in options} | {"HITPR_CONFIG"}
client_help = subprocess.run([os.path.join(BUILD, "bin", "hitpr"), "--help"], capture_output=True, text=True).stdout
client_env = set(re.findall(r"env (HITPR_[A-Z0-9_]+)", client_help))
for need in ("HITPR_SERVER", "HITPR_TOKEN", "HITPR_TLS_CA"):
    if need not in client_env:
        fail(f"hitpr --help does not document {need}")
known_env = server_env | client_env
grpc_port = int(options["listen"].rsplit(":", 1)[1])
metrics_port = int(options["metrics_listen"].rsplit(":", 1)[1])

# ---- Dockerfile --------------------------------------------------------------------------
docker = read("Dockerfile")
ci_scripts = set()
todo = [".ci/run"]
while todo:
    f = todo.pop()
    for s in re.findall(r"scripts/[a-z0-9_-]+\.sh", read(f)):
        if s not in ci_scripts:
            ci_scripts.add(s)
            todo.append(s)
ci_scripts.add("scripts/bundle-libs.sh")  # run by this check, below
for s in re.findall(r"(?:scripts/|/tmp/)([a-z0-9_-]+\.sh)", docker):
    if f"scripts/{s}" not in ci_scripts:
        fail(f"Dockerfile runs scripts/{s}, which CI (.ci/run) never runs")
runtime_stage = docker[docker.rfind("\nFROM "):]
if "bundle-libs.sh" not in docker or "apt-get" in runtime_stage or "install-deps" in runtime_stage:
    fail("Dockerfile: the runtime stage must ship the libraries of scripts/bundle-libs.sh, "
         "not install packages")
if len(re.findall(r"^FROM ", docker, re.M)) < 2:
    fail("Dockerfile: expected a multi-stage build")
users = re.findall(r"^USER (\S+)", docker, re.M)
if not users or users[-1] in ("root", "0"):
    fail("Dockerfile: the final stage must run as a non-root USER")
if not re.search(r'^HEALTHCHECK .*CMD \["hitpr", "health"\]', docker, re.M):
    fail("Dockerfile: HEALTHCHECK must run `hitpr health`")
exposed = {int(p) for l in re.findall(r"^EXPOSE (.*)$", docker, re.M) for p in l.split()}
if exposed != {grpc_port, metrics_port}:
    fail(f"Dockerfile EXPOSE {sorted(exposed)}; the server's default ports are {grpc_port} and {metrics_port}")
env_text = " ".join(re.findall(r"^ENV ((?:.*\\\n)*.*)$", docker, re.M))
env_block = re.findall(r"(HITPR_[A-Z0-9_]+)=(\S+)", env_text)
for name, _ in env_block:
    if name not in known_env:
        fail(f"Dockerfile sets {name}, which no binary reads")
docker_env = dict(env_block)
volume = re.findall(r'^VOLUME \["([^"]+)"\]', docker, re.M)
if not volume or docker_env.get("HITPR_DATA_DIR") != volume[0]:
    fail(f"Dockerfile: VOLUME {volume} must be HITPR_DATA_DIR ({docker_env.get('HITPR_DATA_DIR')})")
for name in ("HITPR_LISTEN", "HITPR_METRICS_LISTEN"):
    if not docker_env.get(name, "").startswith("0.0.0.0:"):
        fail(f"Dockerfile: {name} must listen on 0.0.0.0 inside the container")

# ---- runtime packages cover the binaries' direct libraries ----------------------------------
runtime = set(subprocess.run(["bash", os.path.join(SRC, "scripts/install-deps.sh"), "--list-runtime"],
                             capture_output=True, text=True, check=True).stdout.split())
base = {"libc6", "libgcc-s1", "libstdc++6"}
ldcache = {}
for line in subprocess.run(["/sbin/ldconfig", "-p"], capture_output=True, text=True).stdout.splitlines():
    m = re.match(r"\s+(\S+) \(([^)]*)\) => (\S+)", line)
    if m and "x86-64" in m.group(2) or (m and "64" not in m.group(2)):
        ldcache.setdefault(m.group(1), m.group(3))
for binary in ("hitpr-server", "hitpr", "hitpr-model"):
    path = os.path.join(BUILD, "bin", binary)
    needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]",
                        subprocess.run(["readelf", "-d", path], capture_output=True, text=True).stdout)
    for lib in needed:
        where = ldcache.get(lib)
        if not where:
            fail(f"{binary}: {lib} not in the linker cache")
            continue
        real = os.path.realpath(where)
        out = subprocess.run(["dpkg", "-S", real], capture_output=True, text=True).stdout or \
            subprocess.run(["dpkg", "-S", where], capture_output=True, text=True).stdout
        pkg = out.split(":")[0].strip()
        if pkg and pkg not in runtime | base:
            fail(f"{binary} needs {lib} from package {pkg}, which install-deps.sh --runtime does not install")

# ---- the image's bundle: every library the binaries load, transitively ---------------------
import tempfile
with tempfile.TemporaryDirectory() as bundle:
    bins = [os.path.join(BUILD, "bin", b) for b in ("hitpr", "hitpr-server", "hitpr-model")]
    r = subprocess.run(["bash", os.path.join(SRC, "scripts/bundle-libs.sh"), bundle] + bins,
                       capture_output=True, text=True)
    if r.returncode != 0:
        fail(f"bundle-libs.sh failed: {r.stderr.strip()}")
    have = set(os.listdir(bundle))
    glibc = re.compile(r"^(ld-linux-x86-64|libc|libm|libdl|libpthread|librt|libresolv|libutil|"
                       r"libgcc_s|libstdc\+\+)\.so")
    for f in bins + [os.path.join(bundle, l) for l in sorted(have)]:
        out = subprocess.run(["readelf", "-d", f], capture_output=True, text=True).stdout
        for lib in re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", out):
            if lib not in have and not glibc.match(lib):
                fail(f"bundle: {os.path.basename(f)} needs {lib}, which the bundle lacks")

# ---- docker-compose ----------------------------------------------------------------------
compose = yaml.safe_load(read("deploy/docker-compose.yml"))
srv = compose["services"]["server"]
ports = {int(p.split(":")[1].split("/")[0]) for p in srv["ports"]}
if ports != {grpc_port, metrics_port}:
    fail(f"compose: server ports {ports}")
for name in list(srv.get("environment", {})) + list(compose["services"]["ingest"].get("environment", {})):
    if name not in known_env:
        fail(f"compose: unknown variable {name}")
data_dir = srv["environment"]["HITPR_DATA_DIR"]
if not any(v.split(":")[1] == data_dir for v in srv["volumes"]):
    fail(f"compose: no volume mounted at HITPR_DATA_DIR {data_dir}")
if srv["healthcheck"]["test"][1:] != ["hitpr", "health"]:
    fail("compose: healthcheck must run `hitpr health`")
if "ingest" not in compose["services"] or compose["services"]["ingest"]["command"][0] != "ingest":
    fail("compose: a one-shot ingest job is missing")
for name in ("replica-1", "replica-2"):
    rep = compose["services"].get(name)
    if not rep:
        fail(f"compose: replica service {name} is missing")
        continue
    for var in rep.get("environment", {}):
        if var not in known_env:
            fail(f"compose: {name}: unknown variable {var}")
    if not rep["environment"].get("HITPR_STORE", "").startswith("postgresql://"):
        fail(f"compose: {name} must use the postgres store")
    if rep["healthcheck"]["test"][1:] != ["hitpr", "health"]:
        fail(f"compose: {name}: healthcheck must run `hitpr health`")
if "hitpr-data" not in compose.get("volumes", {}):
    fail("compose: the persistent volume hitpr-data is missing")

# ---- Kubernetes ----------------------------------------------------------------------------
docs = []
kdir = os.path.join(SRC, "deploy/k8s")
for f in sorted(os.listdir(kdir)):
    if f.endswith(".yaml"):
        for d in yaml.safe_load_all(read(f"deploy/k8s/{f}")):
            if d:
                docs.append((f, d))
kinds = {d["kind"] for _, d in docs}
for k in ("StatefulSet", "Service", "ConfigMap", "Secret", "Job", "Deployment",
          "HorizontalPodAutoscaler"):
    if k not in kinds:
        fail(f"k8s: no {k}")
config = {}
for f, d in docs:
    if d["kind"] == "ConfigMap":
        config = yaml.safe_load(d["data"]["hitpr.yaml"])
        for key in config:
            if key not in options:
                fail(f"k8s {f}: config key {key} is no server option")
def hitpr_workload(d):
    if d["kind"] not in ("StatefulSet", "Deployment"):
        return False
    return d["spec"]["template"]["spec"]["containers"][0]["image"].startswith("hitpr")

deployments = set()
for f, d in docs:
    if not hitpr_workload(d):
        continue
    spec = d["spec"]["template"]["spec"]
    c = spec["containers"][0]
    env = {e["name"]: e for e in c.get("env", [])}
    if d["kind"] == "StatefulSet" and not d["spec"].get("volumeClaimTemplates"):
        fail(f"k8s {f}: no PersistentVolumeClaim template")
    if d["kind"] == "Deployment":
        deployments.add(d["metadata"]["name"])
        # Replicas share a postgres store: its URL (with the password) only from a Secret.
        store = env.get("HITPR_STORE", {})
        if "secretKeyRef" not in store.get("valueFrom", {}):
            fail(f"k8s {f}: a Deployment of replicas needs HITPR_STORE from a Secret")
        vols = {v["name"]: v for v in spec.get("volumes", [])}
        if "emptyDir" not in vols.get("data", {}):
            fail(f"k8s {f}: replicas keep nothing durable: the data volume must be an emptyDir")
    cports = {p["name"]: p["containerPort"] for p in c["ports"]}
    if cports.get("grpc") != int(config["listen"].rsplit(":", 1)[1]) or \
            cports.get("metrics") != int(config["metrics_listen"].rsplit(":", 1)[1]):
        fail(f"k8s {f}: container ports {cports} differ from the ConfigMap's listen addresses")
    for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
        if c.get(probe, {}).get("exec", {}).get("command") != ["hitpr", "health"]:
            fail(f"k8s {f}: {probe} must exec `hitpr health`")
    mounts = {m["mountPath"]: m["name"] for m in c["volumeMounts"]}
    if mounts.get(config["data_dir"]) != "data":
        fail(f"k8s {f}: the data volume is not mounted at data_dir {config['data_dir']}")
    if not any(config["tokens_file"].startswith(p + "/") for p in mounts):
        fail(f"k8s {f}: tokens_file {config['tokens_file']} is not on a mounted volume")
    for e in c.get("env", []):
        if e["name"] not in known_env:
            fail(f"k8s {f}: unknown variable {e['name']}")
    res = c.get("resources", {})
    if not res.get("requests") or not res.get("limits"):
        fail(f"k8s {f}: resource requests and limits are required")
    if spec.get("securityContext", {}).get("runAsNonRoot") is not True:
        fail(f"k8s {f}: must run as non-root")
    if "gpu" in f and ("nvidia.com/gpu" not in res.get("limits", {}) or not spec.get("nodeSelector")):
        fail(f"k8s {f}: the GPU variant needs an nvidia.com/gpu limit and a node selector")
for f, d in docs:
    if d["kind"] == "HorizontalPodAutoscaler":
        target = d["spec"]["scaleTargetRef"]
        if target["kind"] != "Deployment" or target["name"] not in deployments:
            fail(f"k8s {f}: the autoscaler scales {target}, no Deployment of replicas")
        metrics = [m["pods"]["metric"]["name"] for m in d["spec"]["metrics"] if m["type"] == "Pods"]
        if "hitpr_queue_depth" not in metrics:
            fail(f"k8s {f}: the autoscaler must follow hitpr_queue_depth")
    if d["kind"] == "Service" and d["metadata"]["name"].startswith("hitpr-postgres"):
        continue
    if d["kind"] == "Service":
        for p in d["spec"]["ports"]:
            if p.get("targetPort") not in ("grpc", "metrics"):
                fail(f"k8s {f}: targetPort {p.get('targetPort')} names no container port")
    if d["kind"] == "Job":
        c = d["spec"]["template"]["spec"]["containers"][0]
        if c["command"][:2] != ["hitpr", "ingest"]:
            fail(f"k8s {f}: the job must run `hitpr ingest`")
        for e in c.get("env", []):
            if e["name"] not in known_env:
                fail(f"k8s {f}: unknown variable {e['name']}")

if errors:
    print("deploy check FAILED:\n  " + "\n  ".join(errors))
    sys.exit(1)
print(f"deploy check OK: {len(options)} server options, {len(docs)} k8s documents, "
      f"runtime packages {sorted(runtime)}")
