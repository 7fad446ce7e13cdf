# syntax=docker/dockerfile:1
#
# The edgetrace image: one binary, `edgetrace <camera|detector|kinematics|arm-driver|gateway>
# --config FILE`. Build from the workspace root:
#   docker build -f deploy/Dockerfile -t edgetrace:local .

FROM rust:1-bookworm AS builder
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        libopencv-dev clang libclang-dev pkg-config protobuf-compiler python3-venv libpython3.11 \
        libusb-1.0-0 libudev1 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /build
COPY . .
# librealsense2 for the camera's RealSense source (on by default): bookworm has no package, so
# the shim over the pyrealsense2 wheel, as `make demo` makes it (docs/realsense.md).
RUN bash scripts/librealsense-shim.sh
# The cache mounts keep the crate downloads and build artefacts between builds; the binary is
# copied out of the cached target dir in the same step, with every shared library it loads but
# glibc's (its ldd closure: OpenCV, libpython and the librealsense shim) into /closure.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/build/target \
    cargo build --release --locked --bin edgetrace \
    && cp target/release/edgetrace /usr/local/bin/edgetrace \
    && mkdir -p /closure \
    && ldd /usr/local/bin/edgetrace | awk '$2 == "=>" && $3 ~ /^\// {print $1, $3}' \
       | grep -Ev '^(libc|libm|libdl|libpthread|librt|libresolv)\.so|^ld-linux' \
       | while read -r name path; do cp -L "$path" "/closure/$name"; done

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends fonts-dejavu-core \
    && rm -rf /var/lib/apt/lists/*
COPY --from=builder /closure/ /opt/edgetrace/lib/
ENV LD_LIBRARY_PATH=/opt/edgetrace/lib
# The gateway's job store; a named volume mounted here starts with this owner. The user's
# uid is fixed, 10001, so that keys made for it on the host (`edgetrace certs --key-owner
# 10001`, mode 0600) are readable in the container through their read-only bind mount.
RUN groupadd --system --gid 10001 edgetrace \
    && useradd --system --uid 10001 --gid 10001 --home-dir /var/lib/edgetrace \
       --shell /usr/sbin/nologin edgetrace \
    && mkdir -p /var/lib/edgetrace /etc/edgetrace \
    && chown edgetrace:edgetrace /var/lib/edgetrace
COPY --from=builder /usr/local/bin/edgetrace /usr/local/bin/edgetrace
USER edgetrace
WORKDIR /var/lib/edgetrace
ENV RUST_LOG=info,zenoh=warn
EXPOSE 8080
ENTRYPOINT ["edgetrace"]
CMD ["--help"]
