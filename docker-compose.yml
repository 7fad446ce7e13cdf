# Three simulated Mover6 cells (the third on a mobile base) and the gateway, all talking
# through one zenohd router over mutual TLS, access-controlled by certificate common name.
# Once, the certificates (into deploy/certs, which git ignores; keys 0600, owned by the
# containers' user 10001; the CA's key in a folder of its own, never in a container):
#   sudo target/release/edgetrace certs --out deploy/certs --ca-dir ~/edgetrace-ca \
#     --cells cell-1,cell-2,cell-3 --readers viewer --key-owner 10001 \
#     --router-config deploy/config/zenohd.json5
# then:
#   export EDGETRACE_TOKEN=$(openssl rand -hex 24) EDGETRACE_READ_TOKEN=$(openssl rand -hex 24)
#   docker compose up --build
# The gateway refuses to start without its tokens: every API call needs one as a bearer token
# (EDGETRACE_READ_TOKEN to read, EDGETRACE_TOKEN to change anything). Each container sees only
# its own certificate, key and the CA certificate, at /run/secrets/ (`secrets:` below).
# See deploy/README.md.
name: edgetrace

# Shared by every edgetrace container: one image, the config dir read-only, the router first.
x-edgetrace: &edgetrace
  image: edgetrace:local
  build:
    context: .
    dockerfile: deploy/Dockerfile
  restart: unless-stopped
  depends_on:
    - router
  volumes:
    - ./deploy/config:/etc/edgetrace:ro
  environment:
    RUST_LOG: info,zenoh=warn

services:
  router:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["-c", "/etc/edgetrace/zenohd.json5"]
    volumes:
      - ./deploy/config:/etc/edgetrace:ro
    secrets: [ca.pem, router.pem, router.key]
    ports:
      # Published so that cells outside this stack (real robots) can connect: only with a
      # certificate of the stack's CA, and only to do what the router's access control allows.
      # TCP for TLS links, UDP for QUIC ones (the cameras' frames).
      - "7447:7447/tcp"
      - "7447:7447/udp"

  gateway:
    <<: *edgetrace
    command: [gateway, --config, /etc/edgetrace/gateway.toml]
    environment:
      RUST_LOG: info,zenoh=warn
      EDGETRACE_TOKEN: ${EDGETRACE_TOKEN:?set EDGETRACE_TOKEN to the API token (16 characters or more)}
      EDGETRACE_READ_TOKEN: ${EDGETRACE_READ_TOKEN:?set EDGETRACE_READ_TOKEN to the read-only API token (16 characters or more)}
    ports:
      - "8080:8080"
    volumes:
      - ./deploy/config:/etc/edgetrace:ro
      - jobs:/var/lib/edgetrace
    secrets: [ca.pem, gateway.pem, gateway.key]

  cell-1-camera:
    <<: *edgetrace
    command: [camera, --config, /etc/edgetrace/cell-1.toml]
    secrets: [ca.pem, cell-1-camera.pem, cell-1-camera.key]
  cell-1-detector:
    <<: *edgetrace
    command: [detector, --config, /etc/edgetrace/cell-1.toml]
    secrets: [ca.pem, cell-1-detector.pem, cell-1-detector.key]
  cell-1-kinematics:
    <<: *edgetrace
    command: [kinematics, --config, /etc/edgetrace/cell-1.toml]
    secrets: [ca.pem, cell-1-kinematics.pem, cell-1-kinematics.key]
  cell-1-arm-driver:
    <<: *edgetrace
    command: [arm-driver, --config, /etc/edgetrace/cell-1.toml]
    secrets: [ca.pem, cell-1-arm-driver.pem, cell-1-arm-driver.key]

  cell-2-camera:
    <<: *edgetrace
    command: [camera, --config, /etc/edgetrace/cell-2.toml]
    secrets: [ca.pem, cell-2-camera.pem, cell-2-camera.key]
  cell-2-detector:
    <<: *edgetrace
    command: [detector, --config, /etc/edgetrace/cell-2.toml]
    secrets: [ca.pem, cell-2-detector.pem, cell-2-detector.key]
  cell-2-kinematics:
    <<: *edgetrace
    command: [kinematics, --config, /etc/edgetrace/cell-2.toml]
    secrets: [ca.pem, cell-2-kinematics.pem, cell-2-kinematics.key]
  cell-2-arm-driver:
    <<: *edgetrace
    command: [arm-driver, --config, /etc/edgetrace/cell-2.toml]
    secrets: [ca.pem, cell-2-arm-driver.pem, cell-2-arm-driver.key]

  # Cell 3's arm driver also drives its simulated mobile base.
  cell-3-camera:
    <<: *edgetrace
    command: [camera, --config, /etc/edgetrace/cell-3.toml]
    secrets: [ca.pem, cell-3-camera.pem, cell-3-camera.key]
  cell-3-detector:
    <<: *edgetrace
    command: [detector, --config, /etc/edgetrace/cell-3.toml]
    secrets: [ca.pem, cell-3-detector.pem, cell-3-detector.key]
  cell-3-kinematics:
    <<: *edgetrace
    command: [kinematics, --config, /etc/edgetrace/cell-3.toml]
    secrets: [ca.pem, cell-3-kinematics.pem, cell-3-kinematics.key]
  cell-3-arm-driver:
    <<: *edgetrace
    command: [arm-driver, --config, /etc/edgetrace/cell-3.toml]
    secrets: [ca.pem, cell-3-arm-driver.pem, cell-3-arm-driver.key]

volumes:
  jobs:

# Each container's TLS files, bind-mounted read-only at /run/secrets/<name>: the CA certificate
# and its own certificate and key. The CA's key is in none of them.
secrets:
  ca.pem: {file: ./deploy/certs/ca.pem}
  router.pem: {file: ./deploy/certs/router.pem}
  router.key: {file: ./deploy/certs/router.key}
  gateway.pem: {file: ./deploy/certs/gateway.pem}
  gateway.key: {file: ./deploy/certs/gateway.key}
  cell-1-camera.pem: {file: ./deploy/certs/cell-1-camera.pem}
  cell-1-camera.key: {file: ./deploy/certs/cell-1-camera.key}
  cell-1-detector.pem: {file: ./deploy/certs/cell-1-detector.pem}
  cell-1-detector.key: {file: ./deploy/certs/cell-1-detector.key}
  cell-1-kinematics.pem: {file: ./deploy/certs/cell-1-kinematics.pem}
  cell-1-kinematics.key: {file: ./deploy/certs/cell-1-kinematics.key}
  cell-1-arm-driver.pem: {file: ./deploy/certs/cell-1-arm-driver.pem}
  cell-1-arm-driver.key: {file: ./deploy/certs/cell-1-arm-driver.key}
  cell-2-camera.pem: {file: ./deploy/certs/cell-2-camera.pem}
  cell-2-camera.key: {file: ./deploy/certs/cell-2-camera.key}
  cell-2-detector.pem: {file: ./deploy/certs/cell-2-detector.pem}
  cell-2-detector.key: {file: ./deploy/certs/cell-2-detector.key}
  cell-2-kinematics.pem: {file: ./deploy/certs/cell-2-kinematics.pem}
  cell-2-kinematics.key: {file: ./deploy/certs/cell-2-kinematics.key}
  cell-2-arm-driver.pem: {file: ./deploy/certs/cell-2-arm-driver.pem}
  cell-2-arm-driver.key: {file: ./deploy/certs/cell-2-arm-driver.key}
  cell-3-camera.pem: {file: ./deploy/certs/cell-3-camera.pem}
  cell-3-camera.key: {file: ./deploy/certs/cell-3-camera.key}
  cell-3-detector.pem: {file: ./deploy/certs/cell-3-detector.pem}
  cell-3-detector.key: {file: ./deploy/certs/cell-3-detector.key}
  cell-3-kinematics.pem: {file: ./deploy/certs/cell-3-kinematics.pem}
  cell-3-kinematics.key: {file: ./deploy/certs/cell-3-kinematics.key}
  cell-3-arm-driver.pem: {file: ./deploy/certs/cell-3-arm-driver.pem}
  cell-3-arm-driver.key: {file: ./deploy/certs/cell-3-arm-driver.key}
