# syntax=docker/dockerfile:1
#
# The edgetrace image: one binary, `edgetrace <camera|detector|kinematics|arm-driver|gateway>
# --config FILE`. Build from the workspace root:
#   docker build -f deploy/Dockerfile -t edgetrace:local .

FROM rust:1-bookworm AS builder
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        libopencv-dev clang libclang-dev pkg-config protobuf-compiler \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /build
COPY . .
# The cache mounts keep the crate downloads and build artefacts between builds; the binary is
# copied out of the cached target dir in the same step.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/build/target \
    cargo build --release --locked --bin edgetrace \
    && cp target/release/edgetrace /usr/local/bin/edgetrace

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        libopencv-core406 libopencv-imgproc406 libopencv-imgcodecs406 fonts-dejavu-core \
    && rm -rf /var/lib/apt/lists/*
# The gateway's job store; a named volume mounted here starts with this owner.
RUN useradd --system --home-dir /var/lib/edgetrace --shell /usr/sbin/nologin edgetrace \
    && mkdir -p /var/lib/edgetrace /etc/edgetrace \
    && chown edgetrace:edgetrace /var/lib/edgetrace
COPY --from=builder /usr/local/bin/edgetrace /usr/local/bin/edgetrace
USER edgetrace
WORKDIR /var/lib/edgetrace
ENV RUST_LOG=info,zenoh=warn
EXPOSE 8080
ENTRYPOINT ["edgetrace"]
CMD ["--help"]
