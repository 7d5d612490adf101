#!/usr/bin/python3
"""hitpr-model eval --protocol pnv on a generated benchmark_datasets folder: two runs over the
same four places of an Oxford test square, run B's submaps identical to run A's, so every
query's nearest database submap of the other run is its own place (recall@1 = 100), and the
CSV is well formed. Usage: pnv_eval_cli.py HITPR_MODEL_BINARY"""
import os, random, struct, subprocess, sys, tempfile

binary = sys.argv[1]
root = tempfile.mkdtemp(prefix="hitpr_pnv_")
random.seed(3)
clouds = [struct.pack("<12288d", *[random.uniform(-1, 1) for _ in range(12288)]) for _ in range(4)]
for run, shift in (("2014-05-19-13-20-57", 0.0), ("2014-06-24-14-20-41", 2.0)):
    d = os.path.join(root, "oxford", run)
    os.makedirs(os.path.join(d, "pointcloud_20m"))
    lines = ["timestamp,northing,easting"]
    for i, c in enumerate(clouds):
        ts = f"14000000000{i:05d}"
        lines.append(f"{ts},{5735712.768124 - 100 + 60 * i + shift},{620084.402381}")
        open(os.path.join(d, "pointcloud_20m", ts + ".bin"), "wb").write(c)
    open(os.path.join(d, "pointcloud_locations_20m.csv"), "w").write("\n".join(lines) + "\n")
csv = os.path.join(root, "out.csv")
r = subprocess.run([binary, "eval", "--dataset", f"pnv:{root}", "--methods", "random", "--config", "tiny",
                    "--threads", "1", "--csv", csv], capture_output=True, text=True)
print(r.stdout, r.stderr[-500:])
assert r.returncode == 0, r.returncode
assert "2 run pairs, 8 query/run pairs" in r.stdout, r.stdout
row = [l for l in r.stdout.splitlines() if l.strip().startswith("random") or "tiny" in l][-1].split()
assert float(row[-2]) == 100.0 and float(row[-1]) == 100.0, row
lines = open(csv).read().splitlines()
assert lines[0] == "method,dataset,n,recall" and len(lines) == 1 + 25 + 1, len(lines)
bad = subprocess.run([binary, "eval", "--dataset", f"pnv:{root}/nonexistent"], capture_output=True, text=True)
assert bad.returncode != 0 and "benchmark_datasets" in bad.stderr, bad.stderr
# embed of the benchmark root: every run, in name order, one row per submap.
npy = os.path.join(root, "all.npy")
e = subprocess.run([binary, "embed", "--dataset", f"pnv:{root}", "--config", "tiny", "--checkpoint", "", "--out", npy],
                   capture_output=True, text=True)
assert e.returncode == 0, e.stderr[-500:]
assert "rows 0-3:" in e.stdout and "rows 4-7:" in e.stdout, e.stdout
raw = open(npy, "rb").read()
assert raw[:6] == b"\x93NUMPY" and b"(8, " in raw[:128], raw[:128]


# embed --rotate-queries: every cloud turned about z by a random yaw. The turn-invariant design
# gives the same descriptors (up to rounding), the paper form does not; --set applies only to a
# random-initialised network, and a bad seed is an error.
def embed(extra):
    out = os.path.join(root, "turned.npy")
    e = subprocess.run([binary, "embed", "--dataset", f"pnv:{root}", "--config", "tiny", "--checkpoint", "",
                        "--out", out] + extra, capture_output=True, text=True)
    assert e.returncode == 0, e.stderr[-500:]
    raw = open(out, "rb").read()
    header = struct.unpack("<H", raw[8:10])[0]
    body = raw[10 + header:]
    return struct.unpack(f"<{len(body) // 4}f", body)
for design, bound in (("yaw_invariant=2", lambda d: d < 1e-3), ("yaw_invariant=0", lambda d: d > 1e-3)):
    upright = embed(["--set", design])
    turned = embed(["--set", design, "--rotate-queries", "5"])
    assert len(upright) == len(turned) == 8 * 64, len(upright)
    diff = max(abs(a - b) for a, b in zip(upright, turned))
    assert bound(diff), (design, diff)
bad = subprocess.run([binary, "embed", "--dataset", f"pnv:{root}", "--config", "tiny", "--checkpoint", "",
                      "--rotate-queries", "x", "--out", npy], capture_output=True, text=True)
assert bad.returncode != 0 and "--rotate-queries" in bad.stderr, bad.stderr[-300:]
# A missing checkpoint is named (--set on a checkpoint takes only inference-only fields; the
# refusal of others is derive_cli.py's).
missing = os.path.join(root, "x.pt")
bad = subprocess.run([binary, "embed", "--dataset", f"pnv:{root}", "--checkpoint", missing,
                      "--set", "polar_rings=2", "--out", npy],
                     capture_output=True, text=True)
assert bad.returncode != 0 and missing in bad.stderr, bad.stderr[-300:]
# --config alone is that configuration with random weights, not the shipped checkpoint: the
# same descriptors as with an empty --checkpoint (in a folder with no installed model either
# way: HITPR_MODEL names none); beside a checkpoint it is refused, not ignored.
alone = os.path.join(root, "alone.npy")
e = subprocess.run([binary, "embed", "--dataset", f"pnv:{root}", "--config", "tiny", "--out", alone],
                   capture_output=True, text=True)
assert e.returncode == 0, e.stderr[-500:]
assert "random-initialised tiny" in e.stderr, e.stderr[-300:]
assert open(alone, "rb").read() == raw
for command in (["embed", "--out", npy], ["eval", "--methods", "random"]):
    bad = subprocess.run([binary, command[0], "--dataset", f"pnv:{root}", "--config", "tiny",
                          "--checkpoint", missing] + command[1:], capture_output=True, text=True)
    assert bad.returncode == 2 and "a checkpoint carries its own configuration" in bad.stderr, \
        bad.stderr[-300:]
print("pnv eval CLI OK")
