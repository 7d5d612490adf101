#!/usr/bin/python3
"""hitpr-model derive end to end: the shipped checkpoint with another polar spectrum, and with
none, keeps its weights (and its local spectra, if it has them): the network's part of a frame's descriptor is the same in both, scaled
by 1 / sqrt(1 + w^2), the spectrum's part has unit norm times w / sqrt(1 + w^2), and the whole is
unit-norm; `embed --set` on a checkpoint gives the derived file's descriptors; local spectra need
--codebook-from, which fits their codebook, and their weight then changes with --set; fields a weight
depends on are refused with the field named, and nothing is written.
Usage: derive_cli.py HITPR_MODEL_BINARY SHIPPED_CHECKPOINT"""
import math, os, re, struct, subprocess, sys, tempfile, zlib

binary, shipped = sys.argv[1], sys.argv[2]
root = tempfile.mkdtemp(prefix="hitpr_derive_")


def run(*args):
    return subprocess.run([binary, *args], capture_output=True, text=True)


def write_png(path, w=151, h=151):
    """An 8-bit grayscale BEV-like frame: an uneven ring of occupied columns around the sensor."""
    rows = b"".join(b"\x00" + bytes((40 + (x * 7 + y * 3) % 200) if 300 < (x - 75) ** 2 + (y - 75) ** 2 < 900
                                    and (x * y) % 5 == 0 and x > 40 else 0 for x in range(w)) for y in range(h))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xffffffff)

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)) +
                chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def read_npy(path):
    data = open(path, "rb").read()
    header_len = struct.unpack("<H", data[8:10])[0]
    header = data[10:10 + header_len].decode()
    shape = tuple(int(v) for v in re.search(r"\(([^)]*)\)", header).group(1).split(",") if v.strip())
    values = struct.unpack("<%df" % (len(data[10 + header_len:]) // 4), data[10 + header_len:])
    return shape, values


seq = os.path.join(root, "seq")
os.makedirs(os.path.join(seq, "imgs"))
write_png(os.path.join(seq, "imgs", "000000.png"))
with open(os.path.join(seq, "pose.txt"), "w") as f:
    f.write("1 0 0 0 0 1 0 0 0 0 1 0\n")

plain, polar = os.path.join(root, "plain.pt"), os.path.join(root, "polar.pt")
d0 = run("derive", "--checkpoint", shipped, "--set", "polar_rings=0", "--out", plain)
assert d0.returncode == 0, d0.stderr
d1 = run("derive", "--checkpoint", shipped, "--set", "polar_rings=4,polar_orders=3,polar_weight_pct=300",
         "--out", polar)
assert d1.returncode == 0, d1.stderr
print(d0.stdout, d1.stdout)
versions = [re.search(r"version (\S+)$", d.stdout.strip()).group(1) for d in (d0, d1)]
assert versions[0] != versions[1], versions
assert "polar_rings=4,polar_orders=3,polar_weight_pct=300" in versions[1], versions[1]


def field(stdout, key, default):
    m = re.search(r'"%s": (\d+)' % key, stdout)
    return int(m.group(1)) if m else default


# The shipped model's local spectra (if any) stay as they are: [network, polar, local].
words = field(d1.stdout, "local_words", 0)
local_dim = words * field(d1.stdout, "local_rings", 4) * (field(d1.stdout, "local_orders", 5) + 1)
wl = field(d1.stdout, "local_weight_pct", 100) / 100 if words else 0.0
net_dim = field(d1.stdout, "d_global", 0)

rows = {}
for name, args in (("plain", ["--checkpoint", plain]), ("polar", ["--checkpoint", polar]),
                   ("set", ["--checkpoint", plain, "--set", "polar_rings=4,polar_orders=3,polar_weight_pct=300"])):
    npy = os.path.join(root, name + ".npy")
    e = run("embed", "--dataset", f"kitti-bev:{seq}", *args, "--threads", "1", "--out", npy)
    assert e.returncode == 0, e.stderr[-800:]
    rows[name] = read_npy(npy)
    print(name, rows[name][0], e.stdout.strip()[-160:])
(n_plain, d_plain), v_plain = rows["plain"]
(n_polar, d_polar), v_polar = rows["polar"]
assert n_plain == n_polar == 1 and d_plain == net_dim + local_dim and d_polar == d_plain + 4 * 4, (
    rows["plain"][0], rows["polar"][0], net_dim, local_dim)
w = 3.0
plain_scale, scale = 1 / math.sqrt(1 + wl * wl), 1 / math.sqrt(1 + w * w + wl * wl)
assert abs(sum(v * v for v in v_polar) - 1) < 1e-5
assert max(abs(a / plain_scale * scale - b) for a, b in zip(v_plain[:net_dim], v_polar[:net_dim])) < 1e-5, \
    "the network's part changed"
spectrum = v_polar[net_dim:net_dim + 16]
assert abs(math.sqrt(sum(v * v for v in spectrum)) - w * scale) < 1e-5, spectrum
assert min(spectrum) >= 0 and max(spectrum) > 0
if words:
    local = v_polar[net_dim + 16:]
    assert abs(math.sqrt(sum(v * v for v in local)) - wl * scale) < 1e-5
assert max(abs(a - b) for a, b in zip(rows["set"][1], v_polar)) < 1e-6, "embed --set differs from derive"

# Local spectra: their codebook is fitted by --codebook-from, and only then.
refit = run("derive", "--checkpoint", plain, "--set", "local_words=4,local_rings=2,local_orders=1",
            "--out", os.path.join(root, "nofit.pt"))
assert refit.returncode == 2 and "codebook-from" in refit.stderr, refit.stderr
assert not os.path.exists(os.path.join(root, "nofit.pt"))
local_pt = os.path.join(root, "local.pt")
d2 = run("derive", "--checkpoint", plain, "--set",
         "local_words=4,local_rings=2,local_orders=1,local_weight_pct=150",
         "--codebook-from", f"kitti-bev:{seq}", "--codebook-frames", "5", "--out", local_pt)
assert d2.returncode == 0, d2.stderr
assert "a 4-word codebook fitted on 1 frames" in d2.stdout, d2.stdout  # the dataset has one
for name, args in (("local", []), ("lighter", ["--set", "local_weight_pct=50"])):
    npy = os.path.join(root, name + ".npy")
    e = run("embed", "--dataset", f"kitti-bev:{seq}", "--checkpoint", local_pt, *args, "--threads", "1",
            "--out", npy)
    assert e.returncode == 0, e.stderr[-800:]
    rows[name] = read_npy(npy)
(n_local, d_local), v_local = rows["local"]
assert d_local == net_dim + 4 * 2 * 2, rows["local"][0]
for name, wv in (("local", 1.5), ("lighter", 0.5)):
    v = rows[name][1]
    s = 1 / math.sqrt(1 + wv * wv)
    assert abs(sum(x * x for x in v) - 1) < 1e-5
    assert abs(math.sqrt(sum(x * x for x in v[net_dim:])) - wv * s) < 1e-5, (name, v[net_dim:])
    assert max(abs(a / plain_scale * s - b) for a, b in zip(v_plain[:net_dim], v[:net_dim])) < 1e-5
if not words:  # a codebook for a model without local spectra is refused
    bad_fit = run("derive", "--checkpoint", plain, "--set", "polar_rings=2", "--codebook-from",
                  f"kitti-bev:{seq}", "--out", os.path.join(root, "badfit.pt"))
    assert bad_fit.returncode == 2 and "local_words" in bad_fit.stderr, bad_fit.stderr
nodata = run("derive", "--checkpoint", plain, "--set", "local_words=4", "--codebook-from",
             "kitti-bev:" + os.path.join(root, "absent"), "--out", os.path.join(root, "nodata.pt"))
assert nodata.returncode == 2 and "absent" in nodata.stderr, nodata.stderr

# Fields a weight depends on are refused, naming the field; nothing is written.
bad_out = os.path.join(root, "bad.pt")
for setting, field in (("d_global=128", "d_global"), ("yaw_invariant=0", "yaw_invariant"),
                       ("polar_rings=99", "polar_rings")):
    bad = run("derive", "--checkpoint", shipped, "--set", setting, "--out", bad_out)
    assert bad.returncode == 2 and field in bad.stderr, (setting, bad.returncode, bad.stderr)
    assert not os.path.exists(bad_out)
    e = run("embed", "--dataset", f"kitti-bev:{seq}", "--checkpoint", shipped, "--set", setting,
            "--out", os.path.join(root, "bad.npy"))
    assert e.returncode != 0 and field in e.stderr, (setting, e.returncode, e.stderr)
usage = run("derive", "--checkpoint", shipped, "--out", bad_out)
assert usage.returncode == 2 and "--checkpoint, --set and --out are required" in usage.stderr, usage.stderr
missing = os.path.join(root, "nope.pt")
gone = run("derive", "--checkpoint", missing, "--set", "polar_rings=2", "--out", bad_out)
assert gone.returncode == 2 and missing in gone.stderr, gone.stderr
print("derive_cli: ok")
