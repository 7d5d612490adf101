#!/usr/bin/python3
"""The paper configuration end to end: the project's own trainer makes a paper-configuration
checkpoint (2.72 M parameters, absolute coordinates; one step on a synthetic KITTI-format drive,
at 1,024 points a cloud so that it fits a test's minute), hitpr-server serves it, `hitpr ingest
--format kitti` stores the drive, and a query of one of its scans finds that scan's place at
rank 1 at distance 0. The same for the lite network with local spectra as its input and at its
pooling (local_input 2, NetVLAD, turn-invariant: the bev-disc pipeline), whose output is the
whole descriptor, and for the residual VLAD (pool=rvlad, 1,280 values). Usage: paper_serve_test.py BIN_DIR"""
import json, os, shutil, signal, socket, subprocess, sys, tempfile

bin_dir = sys.argv[1]
work = tempfile.mkdtemp(prefix="hitpr_paper_serve_")
drive, seq = os.path.join(work, "drive"), os.path.join(work, "seq")
os.makedirs(drive)
os.makedirs(os.path.join(seq, "velodyne"))


def run(args, **kw):
    r = subprocess.run(args, capture_output=True, text=True, timeout=300, **kw)
    assert r.returncode == 0, (args, r.returncode, r.stdout[-2000:], r.stderr[-2000:])
    return r.stdout


# A synthetic drive (hitpr-cloud), laid out as a KITTI sequence: velodyne/*.bin, poses.txt
# (3x4 rows; calib.txt's Tr the identity, so they are the LiDAR's poses).
run([f"{bin_dir}/hitpr-cloud", "synth-drive", "--spacing", "6", "--laps", "1.5", drive])
tum = [list(map(float, line.split())) for line in open(os.path.join(drive, "poses.tum"))]
rows = []
for line in open(os.path.join(drive, "clouds.txt")):
    stamp, name = line.split()
    _, x, y, z, qx, qy, qz, qw = min(tum, key=lambda p: abs(p[0] - float(stamp)))
    r = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
         [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
         [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]]
    rows.append(" ".join(f"{v:.6f}" for v in r[0] + [x] + r[1] + [y] + r[2] + [z]))
    shutil.copy(os.path.join(drive, name), os.path.join(seq, "velodyne", name))
open(os.path.join(seq, "poses.txt"), "w").write("\n".join(rows) + "\n")
open(os.path.join(seq, "calib.txt"), "w").write("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
frames = len(rows)
assert frames >= 30, frames

def serve(config, overrides, expect_name, label):
    """One training step of `config` (the loop is 140 m round: negatives beyond 20 m), served."""
    out = os.path.join(work, "run-" + label)
    run([f"{bin_dir}/hitpr-model", "train", "--config", config, "--set", overrides,
         "--train", f"kitti:{seq}", "--out", out, "--steps", "1", "--tuples-per-step", "1",
         "--threads", "2", "--checkpoint-every", "1", "--eval-every", "1000",
         "--exclude-window", "3", "--negative-radius", "20"])
    checkpoint = os.path.join(out, "last.pt")
    if config == "paper":
        assert os.path.getsize(checkpoint) > 10_000_000, os.path.getsize(checkpoint)  # 2.72 M floats
        info = run([f"{bin_dir}/hitpr-model", "info", "--config", "paper"])
        assert "2,721,408" in info or "2721408" in info, info

    # hitpr-server on that checkpoint.
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    server = subprocess.Popen([f"{bin_dir}/hitpr-server", "--listen", f"127.0.0.1:{port}",
                               "--metrics-listen", "", "--data-dir", os.path.join(work, "data-" + label),
                               "--model", checkpoint], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        h = [f"{bin_dir}/hitpr", "--server", f"127.0.0.1:{port}"]
        assert run(h + ["health", "--wait", "120"]).strip() == "SERVING"
        ingest = run(h + ["ingest", "--map", "m", "--format", "kitti", seq])
        assert f"{frames} added, 0 already there (skipped), 0 failed" in ingest, ingest
        stats = json.loads(run(h + ["stats", "--json"]))
        text = json.dumps(stats)
        assert expect_name in text, text[:2000]
        # Frame 7's scan finds frame 7's place (ids start at 1, in frame order), at distance 0 up
        # to float rounding (a unit float vector's inner product with itself is 1 within about
        # 1e-7; the next place here is 3.7e-5 away).
        q = json.loads(run(h + ["query", "--map", "m", "--k", "3", "--json",
                                os.path.join(seq, "velodyne", "000007.bin")]).splitlines()[0])
        top = q["matches"][0]
        assert top["place_id"] == 8 and top["distance"] < 2e-6, q
        assert abs(top["position"][0] - float(rows[7].split()[3])) < 1e-6, (top, rows[7])
        print(f"{label} checkpoint served: {frames} places, frame 7 at rank 1 "
              f"(distance {top['distance']})")
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=60)


try:
    serve("paper", "num_points=1024", "paper+num_points=1024", "paper")
    serve("lite", "yaw_invariant=2,local_input=2,pool=netvlad,local_rings=5,local_orders=7",
          "local_input", "local-input")
    # The residual VLAD: its 1,280 values (32 words x 40) are the whole descriptor.
    serve("lite", "yaw_invariant=2,local_input=1,pool=rvlad,local_rings=5,local_orders=7",
          "rvlad-pool local-input 40 (1280-d)", "rvlad")
finally:
    shutil.rmtree(work, ignore_errors=True)
