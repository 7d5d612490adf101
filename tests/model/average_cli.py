#!/usr/bin/python3
"""hitpr-model average end to end: the shipped checkpoint averaged with itself is itself (the
model version, which hashes every weight, and the descriptors of a frame are the shipped
file's), and bad inputs fail with the file or flag named.
Usage: average_cli.py HITPR_MODEL_BINARY SHIPPED_CHECKPOINT"""
import os, re, struct, subprocess, sys, tempfile, zlib

binary, shipped = sys.argv[1], sys.argv[2]
root = tempfile.mkdtemp(prefix="hitpr_average_")
out = os.path.join(root, "mean.pt")


def run(*args):
    return subprocess.run([binary, *args], capture_output=True, text=True)


def write_png(path, w=151, h=151):
    """An 8-bit grayscale BEV-like frame: a ring of occupied columns around the sensor."""
    rows = b"".join(b"\x00" + bytes(255 if 300 < (x - 75) ** 2 + (y - 75) ** 2 < 900 and (x * y) % 5 == 0 else 0
                                    for x in range(w)) for y in range(h))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xffffffff)

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)) +
                chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


averaged = run("average", "--checkpoints", f"{shipped},{shipped}", "--out", out)
print(averaged.stdout, averaged.stderr[-500:])
assert averaged.returncode == 0, averaged.returncode
m = re.search(r"the mean of 2 checkpoints, version (\S+)", averaged.stdout)
assert m, averaged.stdout

# One generated kitti-bev frame embedded with the shipped file and with the mean.
seq = os.path.join(root, "seq")
os.makedirs(os.path.join(seq, "imgs"))
write_png(os.path.join(seq, "imgs", "000000.png"))
with open(os.path.join(seq, "pose.txt"), "w") as f:
    f.write("1 0 0 0 0 1 0 0 0 0 1 0\n")
rows = {}
for name, ckpt in (("shipped", shipped), ("mean", out)):
    npy = os.path.join(root, name + ".npy")
    e = run("embed", "--dataset", f"kitti-bev:{seq}", "--checkpoint", ckpt, "--threads", "1", "--out", npy)
    assert e.returncode == 0, e.stderr[-800:]
    v = re.search(r"lite\+yaw_invariant=2[a-z0-9_=,]*-[0-9a-f]{16}", e.stdout + e.stderr)
    assert v, e.stdout + e.stderr[-800:]
    rows[name] = (v.group(0), open(npy, "rb").read())
assert rows["mean"][0] == rows["shipped"][0] == m.group(1), (rows["mean"][0], rows["shipped"][0], m.group(1))
assert rows["mean"][1] == rows["shipped"][1], "the mean of one file twice embeds differently"

# Bad inputs: a missing file is named and nothing is written; no --out is a usage error; an
# option `average` does not take is refused.
missing = os.path.join(root, "nope.pt")
bad = run("average", "--checkpoints", f"{shipped},{missing}", "--out", os.path.join(root, "x.pt"))
assert bad.returncode == 2 and missing in bad.stderr, (bad.returncode, bad.stderr)
assert not os.path.exists(os.path.join(root, "x.pt"))
usage = run("average", "--checkpoints", shipped)
assert usage.returncode == 2 and "--checkpoints and --out are required" in usage.stderr, usage.stderr
flag = run("average", "--checkpoints", shipped, "--out", out, "--steps", "3")
assert flag.returncode == 2 and "takes no option --steps" in flag.stderr, flag.stderr
print("average_cli: ok")
