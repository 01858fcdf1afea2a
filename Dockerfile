# syntax=docker/dockerfile:1
# adaspace server image: multi-stage, the same build command as CI (--locked), a small
# non-root runtime image with the data directory on a volume.
#
#   docker build -t adaspace .
#   docker run -p 50051:50051 -p 9464:9464 -v adaspace-data:/data adaspace
#
# Inside the container the server listens on all interfaces (the defaults are loopback,
# which a container's port mapping cannot reach).

FROM rust:1.95-slim-bookworm AS build
# adaspace-proto's build script compiles the proto with protox (pure Rust): no protoc.
# The server is built without the `plot` feature: it never draws, so plotters is not
# linked and no system library is needed at build or run time.
WORKDIR /src
# The commit, for adaspace_build_info{git_sha} (deploy/compose.yaml passes it through).
ARG ADASPACE_GIT_SHA=unknown
ENV ADASPACE_GIT_SHA=${ADASPACE_GIT_SHA}
COPY . .
# BuildKit cache mounts keep the registry and the compiled dependencies between builds,
# so a source edit recompiles only the workspace's own crates.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --no-default-features --bin adaspace \
 && cp target/release/adaspace /adaspace \
 && strip /adaspace

FROM debian:bookworm-slim
LABEL org.opencontainers.image.title="adaspace" \
      org.opencontainers.image.description="Adaptive discrete action spaces for reinforcement-learning agents, served over gRPC" \
      org.opencontainers.image.licenses="MIT OR Apache-2.0"
# A numeric user, so Kubernetes' runAsNonRoot can verify it (hadolint DL3066).
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin adaspace \
 && mkdir -p /data \
 && chown 10001:10001 /data
COPY --from=build /adaspace /usr/local/bin/adaspace
USER 10001:10001
VOLUME ["/data"]
ENV ADASPACE_LISTEN=0.0.0.0:50051 \
    ADASPACE_METRICS_LISTEN=0.0.0.0:9464 \
    ADASPACE_DATA_DIR=/data \
    ADASPACE_LOG_FORMAT=json \
    ADASPACE_SHUTDOWN_GRACE_SECS=5 \
    ADASPACE_HEALTH_TARGET=http://127.0.0.1:50051
EXPOSE 50051 9464
# The probe is the server's own binary (grpc.health.v1): no curl or grpc_health_probe.
HEALTHCHECK --interval=10s --timeout=5s --start-period=10s --retries=3 \
    CMD ["/usr/local/bin/adaspace", "health"]
# SIGTERM (docker stop) drains and persists; the 5 s grace fits docker's default 10 s.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/adaspace"]
CMD ["serve"]
