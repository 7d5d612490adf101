#!/usr/bin/python3
"""A short hitpr client in Python: health check, ingest a few clouds, query.

Usage: example_client.py HOST:PORT   (stubs from build/python on PYTHONPATH)
Uses Debian's python3-grpcio and python3-numpy (/usr/bin/python3).
"""
import sys

import grpc
import numpy as np

import health_pb2  # grpc.health.v1, generated at the top level (see proto/CMakeLists.txt)
import health_pb2_grpc
from hitpr.v1 import hitpr_pb2, hitpr_pb2_grpc


def cloud(points: np.ndarray, raw: bool) -> hitpr_pb2.PointCloud:
    points = np.ascontiguousarray(points, dtype="<f4")
    return hitpr_pb2.PointCloud(data=points.tobytes(), num_points=len(points),
                                layout=hitpr_pb2.PointCloud.XYZ, raw=raw)


def main() -> int:
    target = sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051"
    channel = grpc.insecure_channel(target)
    health = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=10)
    if health.status != health_pb2.HealthCheckResponse.SERVING:
        print("server not serving:", health.status)
        return 1
    stub = hitpr_pb2_grpc.MapServerStub(channel)
    try:
        stub.CreateMap(hitpr_pb2.CreateMapRequest(name="python-example"), timeout=10)
    except grpc.RpcError as e:
        if e.code() != grpc.StatusCode.ALREADY_EXISTS:
            raise
    info = [m for m in stub.ListMaps(hitpr_pb2.ListMapsRequest(), timeout=10).maps
            if m.name == "python-example"][0]
    n = info.model_points
    rng = np.random.default_rng(7)
    clouds = [rng.uniform(-1, 1, size=(n, 3)) * [1, 1, 0.2] for _ in range(5)]

    def requests():
        for i, c in enumerate(clouds):
            yield hitpr_pb2.IngestRequest(
                map="python-example", sequence=i,
                place=hitpr_pb2.PlaceInput(cloud=cloud(c, raw=False), session="py",
                                           timestamp=float(i), idempotency_key=f"py/{i}"))

    acks = [a for resp in stub.IngestPlaces(requests(), timeout=60) for a in resp.acks]
    assert len(acks) == 5 and all(a.code == 0 for a in acks), acks
    ids = [a.id for a in acks]
    print("ingested places", ids, "(duplicates: %d)" % sum(a.duplicate for a in acks))
    resp = stub.QueryPlace(hitpr_pb2.QueryPlaceRequest(map="python-example", cloud=cloud(clouds[3], raw=False), k=3),
                           timeout=30)
    best = resp.matches[0]
    print("query of cloud 3 -> place %d (distance %.4f, score %.4f)" % (best.place.id, best.distance, best.score))
    assert best.place.id == ids[3], "the stored cloud should be its own best match"
    try:
        stub.QueryPlace(hitpr_pb2.QueryPlaceRequest(map="python-example", cloud=cloud(clouds[0], raw=False), k=0),
                        timeout=10)
        print("k = 0 was accepted")
        return 1
    except grpc.RpcError as e:
        assert e.code() == grpc.StatusCode.INVALID_ARGUMENT, e
        print("k = 0 rejected:", e.details())
    print("python example OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
