#!/usr/bin/python3
"""hitpr-model derive end to end: the shipped checkpoint with another polar spectrum, and with
none, keeps its weights: the network's part of a frame's descriptor is the same in both, scaled
by 1 / sqrt(1 + w^2), the spectrum's part has unit norm times w / sqrt(1 + w^2), and the whole is
unit-norm; `embed --set` on a checkpoint gives the derived file's descriptors; fields a weight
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
assert n_plain == n_polar == 1 and d_plain + 4 * 4 == d_polar, (rows["plain"][0], rows["polar"][0])
w = 3.0
scale = 1 / math.sqrt(1 + w * w)
assert abs(sum(v * v for v in v_polar) - 1) < 1e-5
assert max(abs(a * scale - b) for a, b in zip(v_plain, v_polar[:d_plain])) < 1e-5, "the network's part changed"
spectrum = v_polar[d_plain:]
assert abs(math.sqrt(sum(v * v for v in spectrum)) - w * scale) < 1e-5, spectrum
assert min(spectrum) >= 0 and max(spectrum) > 0
assert max(abs(a - b) for a, b in zip(rows["set"][1], v_polar)) < 1e-6, "embed --set differs from derive"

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
assert gone.returncode == 1 and missing in gone.stderr, gone.stderr
print("derive_cli: ok")
