#!/usr/bin/python3
"""Chaos: ROUNDS x SIGKILL of hitpr-server at random moments during a PLACES-place ingest.

Each round starts the server, streams the places not yet acknowledged (IngestPlaces, each
with an idempotency key), kills the server with SIGKILL after a random number of acks and a
random 0-30 ms, and records
every ack the client received before the kill. After the last round the ingest is completed,
the server restarted, and the script checks: every acknowledged place is there with its id
(GetPlace), nothing is stored twice (place count == distinct keys), and store == index (a
descriptor query of each of 200 sampled places returns that place first). Prints the figures
as one JSON line. Aims only at 127.0.0.1; bounded in rounds and time.
--prefill N first fills the map with N places by descriptor (no kills), so that the kills and
restarts happen on a map of that size (a million: the scale benchmark's kill -9 check); the
check then also counts them and looks up a sample of 1,000. A prefilled map is flat.
Usage: sigkill_ingest.py BUILD_DIR [--rounds 20] [--places 5000] [--seed 1] [--prefill 0]
"""
import argparse, json, os, random, shutil, signal, socket, struct, subprocess, sys, tempfile, time

ap = argparse.ArgumentParser()
ap.add_argument("build")
ap.add_argument("--rounds", type=int, default=20)
ap.add_argument("--places", type=int, default=5000)
ap.add_argument("--seed", type=int, default=1)
ap.add_argument("--prefill", type=int, default=0)
args = ap.parse_args()
sys.path.insert(0, os.path.join(args.build, "python"))
import grpc  # noqa: E402
import health_pb2, health_pb2_grpc  # noqa: E402
from hitpr.v1 import hitpr_pb2, hitpr_pb2_grpc  # noqa: E402

rng = random.Random(args.seed)
data_dir = tempfile.mkdtemp(prefix="hitpr_chaos_")


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


port = free_port()
target = f"127.0.0.1:{port}"


def start():
    t0 = time.time()
    proc = subprocess.Popen([os.path.join(args.build, "bin", "hitpr-server"), "--listen", target, "--data-dir", data_dir,
                             "--model", "random", "--model-config", "tiny", "--threads", "1", "--metrics-listen", "",
                             "--log-level", "warn"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while time.time() - t0 < 600:
        # A fresh channel per try: a failed connect would otherwise back off for seconds.
        ch = grpc.insecure_channel(target)
        try:
            if health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(), timeout=0.5).status == 1:
                return proc, ch, time.time() - t0
        except grpc.RpcError:
            ch.close()
            time.sleep(0.02)
    raise SystemExit("server did not become SERVING in 600 s")


def place(i):
    prng = random.Random(i)
    pts = struct.pack("<768f", *[prng.uniform(-1, 1) for _ in range(768)])
    return hitpr_pb2.PlaceInput(cloud=hitpr_pb2.PointCloud(data=pts, num_points=256, layout=hitpr_pb2.PointCloud.XYZ, raw=False),
                                session="chaos", timestamp=i, idempotency_key=f"chaos/{i}")


def prefill(stub):
    """args.prefill places by descriptor (random unit vectors of the tiny model's 64-d), keys
    fill/i, in one stream; returns {i: id} of the acknowledged ones."""
    import numpy as np
    dim = 64
    def requests():
        gen = np.random.default_rng(args.seed)
        for start in range(0, args.prefill, 10000):
            block = gen.standard_normal((min(10000, args.prefill - start), dim)).astype(np.float32)
            block /= np.linalg.norm(block, axis=1, keepdims=True)
            for j, row in enumerate(block):
                i = start + j
                yield hitpr_pb2.IngestRequest(map="chaos", sequence=i, place=hitpr_pb2.PlaceInput(
                    descriptor_values=row.tolist(), session="fill", timestamp=i, idempotency_key=f"fill/{i}"))
    got = {}
    for resp in stub.IngestPlaces(requests(), timeout=3600):
        for a in resp.acks:
            if a.code == 0:
                got[a.sequence] = a.id
    return got


prefill_acked, prefill_s = {}, 0.0
acked = {}  # index -> id
restart_s = []
lost_connection_rounds = 0
for rnd in range(args.rounds + 1):
    proc, ch, up = start()
    if rnd > 0:
        restart_s.append(up)
    stub = hitpr_pb2_grpc.MapServerStub(ch)
    if rnd == 0:
        # Prefilled: an exact index, so that the store == index check below is exact at any size
        # (an IVF index's 8-bit codes cannot rank the random model's near-identical descriptors
        # of the chaos clouds).
        settings = hitpr_pb2.MapSettings(index_type="flat" if args.prefill else "")
        stub.CreateMap(hitpr_pb2.CreateMapRequest(name="chaos", settings=settings), timeout=10)
        if args.prefill:
            t_fill = time.time()
            prefill_acked = prefill(stub)
            prefill_s = time.time() - t_fill
    todo = [i for i in range(args.places) if i not in acked]
    last_round = rnd == args.rounds

    def requests():
        for seq, i in enumerate(todo):
            yield hitpr_pb2.IngestRequest(map="chaos", place=place(i), sequence=i)

    # The kill comes after a random number of acks in this round (so that every round is
    # cut mid-stream, 20 rounds spread over the whole ingest) plus a random 0-30 ms, while
    # more messages are in flight.
    killer = None if last_round else rng.randint(1, 2 * args.places // max(args.rounds, 1))
    seen = 0
    try:
        for resp in stub.IngestPlaces(requests(), timeout=600):
            for a in resp.acks:
                if a.code == 0:
                    if a.sequence in acked and acked[a.sequence] != a.id:
                        raise SystemExit(f"place {a.sequence} acked twice with ids {acked[a.sequence]} and {a.id}")
                    acked[a.sequence] = a.id
                    seen += 1
            if killer and seen >= killer:
                time.sleep(rng.uniform(0, 0.03))
                proc.send_signal(signal.SIGKILL)
                killer = None
    except grpc.RpcError:
        lost_connection_rounds += 1
    if not last_round:
        if killer:  # the ingest finished before the kill moment: kill now
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        ch.close()
    else:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=300)
        ch.close()

# Verify after a final restart.
proc, ch, up = start()
stub = hitpr_pb2_grpc.MapServerStub(ch)
missing = 0
for i, pid in acked.items():
    try:
        p = stub.GetPlace(hitpr_pb2.GetPlaceRequest(map="chaos", id=pid), timeout=10).place
        if p.idempotency_key != f"chaos/{i}":
            missing += 1
    except grpc.RpcError:
        missing += 1
for i in rng.sample(sorted(prefill_acked), min(1000, len(prefill_acked))):
    try:
        p = stub.GetPlace(hitpr_pb2.GetPlaceRequest(map="chaos", id=prefill_acked[i]), timeout=10).place
        if p.idempotency_key != f"fill/{i}":
            missing += 1
    except grpc.RpcError:
        missing += 1
stored = [m for m in stub.ListMaps(hitpr_pb2.ListMapsRequest(), timeout=10).maps if m.name == "chaos"][0].num_places
stored -= len(prefill_acked)
mismatch = 0
for i in rng.sample(sorted(acked), min(200, len(acked))):
    got = stub.GetPlace(hitpr_pb2.GetPlaceRequest(map="chaos", id=acked[i], include_descriptor=True), timeout=10)
    q = stub.QueryByDescriptor(hitpr_pb2.QueryByDescriptorRequest(map="chaos", descriptor_values=got.descriptor_values, k=1), timeout=10)
    if not q.matches or q.matches[0].place.id != acked[i]:
        mismatch += 1
proc.send_signal(signal.SIGTERM)
proc.wait(timeout=300)
shutil.rmtree(data_dir, ignore_errors=True)
restart_s.sort()
result = {"rounds": args.rounds, "places": args.places, "prefill": args.prefill, "prefill_acknowledged": len(prefill_acked),
          "prefill_s": round(prefill_s, 1), "acknowledged": len(acked), "acknowledged_lost": missing,
          "stored": stored, "stored_twice": stored - len(acked), "index_mismatch_of_200": mismatch,
          "restart_s_median": round(restart_s[len(restart_s) // 2], 3) if restart_s else None,
          "restart_s_max": round(restart_s[-1], 3) if restart_s else None, "streams_broken_by_kill": lost_connection_rounds}
print(json.dumps(result))
ok = missing == 0 and stored == len(acked) == args.places and mismatch == 0 and len(prefill_acked) == args.prefill
sys.exit(0 if ok else 1)
