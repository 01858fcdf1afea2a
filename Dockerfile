# adaspace server image: multi-stage, the same build command as CI (--locked), a small
# non-root runtime image with the data directory on a volume.
#
#   docker build -t adaspace .
#   docker run -p 50051:50051 -p 9464:9464 -v adaspace-data:/data adaspace
#
# Inside the container the server listens on all interfaces (the defaults are loopback,
# which a container's port mapping cannot reach).

FROM rust:1.89-slim-bookworm AS build
# adaspace-proto's build script compiles the proto with protox (pure Rust): no protoc.
# The server is built without the `plot` feature: it never draws, so plotters is not
# linked and no system library is needed at build or run time.
WORKDIR /src
COPY . .
RUN cargo build --release --locked --no-default-features --bin adaspace \
 && cp target/release/adaspace /adaspace \
 && strip /adaspace

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin adaspace \
 && mkdir -p /data \
 && chown adaspace:adaspace /data
COPY --from=build /adaspace /usr/local/bin/adaspace
USER adaspace
VOLUME ["/data"]
ENV ADASPACE_LISTEN=0.0.0.0:50051 \
    ADASPACE_METRICS_LISTEN=0.0.0.0:9464 \
    ADASPACE_DATA_DIR=/data \
    ADASPACE_LOG_FORMAT=json \
    ADASPACE_SHUTDOWN_GRACE_SECS=5
EXPOSE 50051 9464
# SIGTERM (docker stop) drains and persists; the 5 s grace fits docker's default 10 s.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/adaspace"]
CMD ["serve"]
