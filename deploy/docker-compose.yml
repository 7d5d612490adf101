# hitpr: the map server with a persistent volume, and a one-shot ingest job.
#   docker compose -f deploy/docker-compose.yml up -d server
#   DATASET=/path/to/kitti-bev/06 docker compose -f deploy/docker-compose.yml run --rm ingest
# Or replicas over PostgreSQL (docs/replicas.md): two hitpr-server replicas on one database.
#   HITPR_PG_PASSWORD=... docker compose -f deploy/docker-compose.yml --profile replicas up -d
#   clients: --server 127.0.0.1:50061,127.0.0.1:50062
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
  postgres:
    image: postgres:15-bookworm
    profiles: ["replicas"]
    restart: unless-stopped
    environment:
      POSTGRES_USER: hitpr
      POSTGRES_DB: hitpr
      POSTGRES_PASSWORD: "${HITPR_PG_PASSWORD:?set HITPR_PG_PASSWORD}"
    volumes:
      - hitpr-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "hitpr", "-d", "hitpr"]
      interval: 5s
      retries: 12
  replica-1: &replica
    image: hitpr:latest
    profiles: ["replicas"]
    restart: unless-stopped
    depends_on:
      postgres:
        condition: service_healthy
    ports:
      - "50061:50051"
    environment:
      HITPR_LISTEN: "0.0.0.0:50051"
      HITPR_METRICS_LISTEN: "0.0.0.0:9464"
      HITPR_DATA_DIR: "/tmp/hitpr"   # nothing durable: the store is PostgreSQL
      HITPR_STORE: "postgresql://hitpr:${HITPR_PG_PASSWORD}@postgres:5432/hitpr"
      HITPR_THREADS: "0"
      HITPR_TOKENS_FILE: "/etc/hitpr/tokens.txt"
    volumes:
      - ./tokens.txt:/etc/hitpr/tokens.txt:ro
    healthcheck:
      test: ["CMD", "hitpr", "health"]   # SERVING only after catching up with the store
      interval: 15s
      timeout: 5s
      start_period: 60s
      retries: 3
    stop_signal: SIGTERM
    stop_grace_period: 40s
  replica-2:
    <<: *replica
    ports:
      - "50062:50051"
volumes:
  hitpr-data:
  hitpr-pg:
