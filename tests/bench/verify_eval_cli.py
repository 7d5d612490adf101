#!/usr/bin/python3
"""hitpr-verify-eval on a generated raw KITTI sequence (kitti:PATH): 21 synthetic HDL scans along
a street (hitpr-cloud synth), then 21 back along it the other way, 0.8 m to the side. The
descriptors are the frames' positions, so every revisit's first candidate is its place; the
program must register those reverse revisits to their ground-truth relative pose, reject the
other candidates, and refuse bad input with the flag named.
Usage: verify_eval_cli.py HITPR_CLOUD HITPR_VERIFY_EVAL"""
import math, os, re, struct, subprocess, sys, tempfile

cloud_bin, verify_bin = sys.argv[1], sys.argv[2]
root = tempfile.mkdtemp(prefix="hitpr_verify_eval_")
seq = os.path.join(root, "seq")
os.makedirs(os.path.join(seq, "velodyne"))
frames = [(10 + 3 * i, 0.0, 0.0) for i in range(21)] + [(71 - 3 * j, 0.8, math.pi) for j in range(21)]
poses = []
for n, (x, y, yaw) in enumerate(frames):
    subprocess.run([cloud_bin, "synth", os.path.join(seq, "velodyne", f"{n:06d}.bin"), "--x", str(x),
                    "--y", str(y), "--yaw", str(yaw)], check=True, capture_output=True)
    c, s = math.cos(yaw), math.sin(yaw)
    poses.append(f"{c} {-s} 0 {x} {s} {c} 0 {y} 0 0 1 0")
open(os.path.join(seq, "poses.txt"), "w").write("\n".join(poses) + "\n")
open(os.path.join(seq, "times.txt"), "w").write("\n".join(str(0.5 * n) for n in range(len(frames))) + "\n")
# Tr = identity: the camera poses above are the LiDAR's.
open(os.path.join(seq, "calib.txt"), "w").write("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")


def npy(path, rows):
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (%d, %d), }" % (len(rows), len(rows[0]))
    header += " " * ((64 - (10 + len(header) + 1) % 64) % 64) + "\n"
    flat = [v for r in rows for v in r]
    open(path, "wb").write(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() +
                           struct.pack(f"<{len(flat)}f", *flat))
    return path


descriptors = npy(os.path.join(root, "d.npy"), [[x / 10, y / 10, 0.0, 0.0] for x, y, _ in frames])


def run(*extra):
    return subprocess.run([verify_bin, "--dataset", f"kitti:{seq}", "--descriptors", descriptors,
                           "--exclude", "10"] + list(extra), capture_output=True, text=True)


def number(pattern, text):
    m = re.search(pattern, text)
    assert m, (pattern, text)
    return float(m.group(1))


csv = os.path.join(root, "out.csv")
candidates_csv = os.path.join(root, "candidates.csv")
for extra in ([], ["--rotate-queries", "3"]):
    r = run("--csv", csv, "--candidates-csv", candidates_csv, *extra)
    print(r.stdout, r.stderr[-500:])
    assert r.returncode == 0, r.returncode
    out = r.stdout
    # Queries: frames 10..41; revisits: the second pass's frames with their place in the database.
    assert "42 frames, 32 queries (17 revisits within 10 m, 17 with a frame within 5 m)" in out, out
    assert number(r"recall@1 \(10 m\): [\d.]+ by descriptor, ([\d.]+) after", out) == 100.0
    # Every revisit is the other way round; their relative poses are recovered.
    assert number(r"reverse-direction revisits: (\d+);", out) == 17
    assert number(r"precision ([\d.]+), recall", out) == 100.0
    # At most 2 of the 17 unverified: the synthetic street is nearly its own mirror image, and a
    # reverse revisit's registration can settle on the half-turned heading (2 of 17 with the
    # truncating BEV grid).
    assert number(r"precision [\d.]+, recall ([\d.]+)", out) >= 88.0
    assert number(r"translation median ([\d.]+) m", out) <= 0.3
    assert number(r"yaw median ([\d.]+) deg", out) <= 1.0
    # The verified closures alone: each a reverse revisit, posed within the same bounds.
    assert 15 <= number(r"the (\d+) verified loop closures", out) <= 17
    assert number(r"verified loop closures .*translation median ([\d.]+) m", out) <= 0.3
    assert number(r"verified loop closures .*yaw median ([\d.]+) deg", out) <= 1.0
    lines = open(csv).read().splitlines()
    assert lines[0].startswith("query,top1,top1_m,claim,") and len(lines) == 1 + 32, len(lines)
    # One row per registered candidate, in the descriptor's order; the server's count (every
    # verified candidate) read back from the rows, and each verified claim among them.
    rows = [l.split(",") for l in open(candidates_csv).read().splitlines()]
    head = rows[0]
    assert head[:4] == ["query", "rank", "frame", "metres"] and head[-3:] == ["verified", "view_share", "place_view_share"], head
    col = {name: i for i, name in enumerate(head)}
    # The view share is the query's own: one value per query; these whole scans of a street with
    # nothing ahead or behind look into 0.45-0.7 of the azimuth (real ones at least 0.76), over
    # twice a 70-degree view. The place's share is its own cloud's, measured the same way: one
    # value per place.
    for row in rows[1:]:
        assert 0.4 <= float(row[col["view_share"]]) <= 1.0, row
        assert 0.4 <= float(row[col["place_view_share"]]) <= 1.0, row
    assert len({(row[col["query"]], row[col["view_share"]]) for row in rows[1:]}) == \
        len({row[col["query"]] for row in rows[1:]})
    assert len({(row[col["frame"]], row[col["place_view_share"]]) for row in rows[1:]}) == \
        len({row[col["frame"]] for row in rows[1:]})
    by_query = {}
    for row in rows[1:]:
        by_query.setdefault(int(row[col["query"]]), []).append(row)
    assert sorted(by_query) == list(range(10, 42)), sorted(by_query)
    for q, cands in by_query.items():
        assert [int(c[col["rank"]]) for c in cands] == list(range(len(cands))), q
        assert len(cands) == min(10, q - 10 + 1), (q, len(cands))  # the database: frames <= q - 10
    far = sum(any(c[col["verified"]] == "1" and float(c[col["metres"]]) > 20 for c in cands)
              for cands in by_query.values())
    right = sum(any(c[col["verified"]] == "1" and float(c[col["t_err"]]) < 2 and float(c[col["yaw_err_deg"]]) < 5
                    for c in cands) for cands in by_query.values())
    server = re.search(r"as the server answers \(every verified candidate\): (\d+) queries with a verified "
                       r"candidate more than 20 m away \((\d+) candidates\); (\d+) queries with a right one", out)
    assert server, out
    assert (far, right) == (int(server.group(1)), int(server.group(3))), (far, right, server.group(0))
    assert right >= 15, right
    for line in lines[1:]:
        f = line.split(",")
        if f[9] == "1":  # a verified claim is a verified candidate of its query
            assert any(c[col["frame"]] == f[3] and c[col["verified"]] == "1" for c in by_query[int(f[0])]), line

# Queries and places cut to a 70-degree forward view (a map made with a narrow sensor): every
# query is a narrow view, and whatever is verified fits at least the narrow-view bound.
r = run("--query-fov", "70", "--place-fov", "70", "--candidates-csv", candidates_csv)
assert r.returncode == 0, r.stderr
assert "places: the points within +-35 deg of forward" in r.stdout, r.stdout
rows = [l.split(",") for l in open(candidates_csv).read().splitlines()]
col = {name: i for i, name in enumerate(rows[0])}
assert len(rows) > 1
for row in rows[1:]:
    assert float(row[col["view_share"]]) <= 0.23, row  # 70 degrees and a sector either side
    assert float(row[col["place_view_share"]]) <= 0.23, row  # the places too
    if row[col["verified"]] == "1":
        assert float(row[col["fitness"]]) >= 0.90, row

# A map with place views (2 per place): place j's second view is frame j + 10's descriptor, so
# a narrow query q, which searches the views, finds place q - 10 first at distance 0, where its
# descriptor alone finds its nearest frame; the first views are all zeros, which are skipped.
views = npy(os.path.join(root, "views.npy"),
            [v for j in range(len(frames)) for v in ([0.0] * 4, [frames[j + 10][0] / 10, frames[j + 10][1] / 10, 0.0, 0.0]
                                                      if j + 10 < len(frames) else [0.0] * 4)])
def top1(out_csv):
    return {int(l.split(",")[0]): int(l.split(",")[1]) for l in open(out_csv).read().splitlines()[1:]}
for fov in ("70", "360"):
    plain_run = run("--query-fov", fov, "--csv", csv, "--candidates-csv", candidates_csv)
    assert plain_run.returncode == 0, plain_run.stderr
    plain_top = top1(csv)
    shares = {}
    for l in open(candidates_csv).read().splitlines()[1:]:
        f = l.split(",")
        shares[int(f[0])] = float(f[14])
    viewed = run("--query-fov", fov, "--csv", csv, "--place-view-descriptors", views, "--place-views", "2")
    assert viewed.returncode == 0, viewed.stderr
    narrow = {q for q, share in shares.items() if share < 0.6}
    assert f"place views: 2 per place, searched for {len(narrow)} narrow queries of 32" in viewed.stdout, viewed.stdout
    if fov == "70":
        assert len(narrow) == 32, shares
    for q, t in top1(csv).items():
        assert t == (q - 10 if q in narrow else plain_top[q]), (fov, q, t, plain_top[q])
for argv, text in (
    (["--place-view-descriptors", descriptors, "--place-views", "2"], "--place-view-descriptors: "),
    (["--place-view-descriptors", npy(os.path.join(root, "narrow.npy"), [[0.0, 0.0]] * 42), "--place-views", "1"],
     "--place-view-descriptors: 2 columns, expected 4"),
    (["--place-views", "2"], "--place-view-descriptors"),
    (["--place-view-descriptors", views, "--place-views", "9"], "--place-views"),
):
    bad = run(*argv)
    assert bad.returncode != 0 and text in bad.stderr, (argv, bad.stderr)

# Another ground truth for the relative poses: the same poses as KITTI camera poses with a Tr
# that is the identity gives the same figures; a Tr that moves the LiDAR 1 m forward of the
# camera leaves the revisits alone and moves every reverse revisit's true relative pose by 2 m.
plain = run()
assert plain.returncode == 0
open(os.path.join(root, "tr.txt"), "w").write("07 1 0 0 0 0 1 0 0 0 0 1 0\n08 1 0 0 -1 0 1 0 0 0 0 1 0\n")
same = run("--truth-poses", os.path.join(seq, "poses.txt"), "--truth-calib", os.path.join(root, "tr.txt"),
           "--truth-calib-key", "07 ")
untimed = lambda text: [l for l in text.splitlines() if not l.startswith("time per")]
assert same.returncode == 0 and untimed(same.stdout) == untimed(plain.stdout), (same.stdout, same.stderr)
moved = run("--truth-poses", os.path.join(seq, "poses.txt"), "--truth-calib", os.path.join(root, "tr.txt"),
            "--truth-calib-key", "08 ")
assert moved.returncode == 0, moved.stderr
assert "17 revisits within 10 m" in moved.stdout and number(r"recall@1 \(10 m\): ([\d.]+)", moved.stdout) == 100.0
assert number(r"translation median ([\d.]+) m", moved.stdout) > 1.5, moved.stdout

# Bad input: the flag or field named (an output that cannot be written after the evaluation).
short = npy(os.path.join(root, "short.npy"), [[0.0, 0.0]] * 5)
for argv, text in (
    (["--dataset", f"pnv:{seq}", "--descriptors", descriptors], "without a metric scale"),
    (["--dataset", seq, "--descriptors", descriptors], "expected FORMAT:PATH"),
    (["--dataset", f"kitti:{root}/missing", "--descriptors", descriptors], "velodyne"),
    (["--dataset", f"kitti:{seq}", "--descriptors", short], "--descriptors: " + short),
    (["--dataset", f"kitti:{seq}", "--descriptors", os.path.join(root, "none.npy")], "--descriptors: "),
    (["--dataset", f"kitti:{seq}", "--descriptors", descriptors, "--truth-poses", os.path.join(seq, "poses.txt")],
     "--truth-calib"),
    (["--dataset", f"kitti:{seq}", "--descriptors", descriptors, "--truth-poses", os.path.join(seq, "times.txt"),
      "--truth-calib", os.path.join(root, "tr.txt"), "--truth-calib-key", "07 "], "times.txt"),
    (["--dataset", f"kitti:{seq}", "--descriptors", descriptors, "--truth-poses", os.path.join(seq, "poses.txt"),
      "--truth-calib", os.path.join(root, "tr.txt"), "--truth-calib-key", "09 "], "no line starts with '09 '"),
    (["--dataset", f"kitti:{seq}", "--descriptors", descriptors, "--exclude", "10", "--candidates-csv",
      os.path.join(root, "missing", "c.csv")], "--candidates-csv " + os.path.join(root, "missing", "c.csv")),
):
    bad = subprocess.run([verify_bin] + argv, capture_output=True, text=True)
    assert bad.returncode != 0 and text in bad.stderr, (argv, bad.stderr)
print("ok")
