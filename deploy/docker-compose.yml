# hitpr: the map server with a persistent volume, and a one-shot ingest job.
#   docker compose -f deploy/docker-compose.yml up -d server
#   DATASET=/path/to/kitti-bev/06 docker compose -f deploy/docker-compose.yml run --rm ingest
# Tokens: deploy/tokens.txt (NAME SCOPE TOKEN per line, see server/auth.h); the ingest job
# uses the 'write' one from HITPR_TOKEN. TLS: mount certificates and set HITPR_TLS_*.
name: hitpr
services:
  server:
    image: hitpr:latest
    build:
      context: ..
      dockerfile: Dockerfile
    restart: unless-stopped
    ports:
      - "50051:50051"   # gRPC (hitpr.v1.MapServer, grpc.health.v1)
      - "9464:9464"     # Prometheus /metrics
    environment:
      HITPR_LISTEN: "0.0.0.0:50051"
      HITPR_METRICS_LISTEN: "0.0.0.0:9464"
      HITPR_DATA_DIR: "/var/lib/hitpr"
      HITPR_THREADS: "0"
      HITPR_TOKENS_FILE: "/etc/hitpr/tokens.txt"
    volumes:
      - hitpr-data:/var/lib/hitpr
      - ./tokens.txt:/etc/hitpr/tokens.txt:ro
    healthcheck:
      test: ["CMD", "hitpr", "health"]
      interval: 15s
      timeout: 5s
      start_period: 60s
      retries: 3
    stop_signal: SIGTERM
    stop_grace_period: 40s   # drain_timeout_s (30) plus margin
  ingest:
    image: hitpr:latest
    profiles: ["jobs"]
    depends_on:
      server:
        condition: service_healthy
    entrypoint: ["hitpr"]
    command: ["ingest", "--map", "${MAP:-default}", "--format", "${FORMAT:-kitti-bev}", "/data"]
    environment:
      HITPR_SERVER: "server:50051"
      HITPR_TOKEN: "${HITPR_WRITE_TOKEN:?set HITPR_WRITE_TOKEN to a write token of tokens.txt}"
    volumes:
      - ${DATASET:?set DATASET to the dataset folder}:/data:ro
    restart: "no"
volumes:
  hitpr-data:
