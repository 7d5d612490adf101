# hitpr map server container (CPU). Multi-stage: the build stage installs the toolchain with
# the same script CI runs (scripts/install-deps.sh), builds with scripts/build.sh and installs
# into /opt/hitpr, with every shared library the binaries load in /opt/hitpr/lib
# (scripts/bundle-libs.sh: ldd's closure, nothing else); the runtime stage is bookworm-slim
# with that folder: the binaries, their libraries and the default model, no package installs.
#
#   docker build -t hitpr .
#   docker run -p 50051:50051 -p 9464:9464 -v hitpr-data:/var/lib/hitpr hitpr
#
# Configuration is by environment (every option of `hitpr-server --help` as HITPR_<NAME>).
# GPU variant: see deploy/README.md (same sources, CUDA base image and a CUDA LibTorch).

FROM debian:bookworm AS build
WORKDIR /src
COPY scripts/install-deps.sh scripts/install-deps.sh
RUN bash scripts/install-deps.sh
COPY . .
RUN HITPR_BUILD_DIR=/build bash scripts/build.sh -DHITPR_BUILD_TESTS=OFF -DCMAKE_INSTALL_PREFIX=/opt/hitpr \
 && cmake --install /build --prefix /opt/hitpr \
 && bash scripts/bundle-libs.sh /opt/hitpr/lib/runtime /opt/hitpr/bin/*

FROM debian:bookworm-slim AS runtime
COPY --from=build /opt/hitpr /opt/hitpr
RUN echo /opt/hitpr/lib/runtime > /etc/ld.so.conf.d/hitpr.conf && ldconfig \
 && useradd --system --uid 10001 --home-dir /var/lib/hitpr --shell /usr/sbin/nologin hitpr \
 && mkdir -p /var/lib/hitpr /etc/hitpr \
 && chown hitpr:hitpr /var/lib/hitpr
ENV PATH=/opt/hitpr/bin:$PATH \
    HITPR_LISTEN=0.0.0.0:50051 \
    HITPR_METRICS_LISTEN=0.0.0.0:9464 \
    HITPR_DATA_DIR=/var/lib/hitpr \
    HITPR_SERVER=127.0.0.1:50051 \
    HITPR_LOG_LEVEL=info
USER hitpr
VOLUME ["/var/lib/hitpr"]
EXPOSE 50051 9464
# gRPC health (grpc.health.v1), open without a token; with TLS set HITPR_TLS_CA (and
# HITPR_TLS_SERVER_NAME) so that the check connects the way clients do.
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 CMD ["hitpr", "health"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["hitpr-server"]
