# Three simulated Mover6 cells (the third on a mobile base) and the gateway, all talking
# through one zenohd router over mutual TLS, access-controlled by certificate common name.
# Once, the certificates (into deploy/config/certs, mounted with the configs):
#   cargo run --release -- certs --out deploy/config/certs --cells cell-1,cell-2,cell-3 \
#     --readers viewer --router-config deploy/config/zenohd.json5
# then:
#   EDGETRACE_TOKEN=$(openssl rand -hex 24) docker compose up --build
# The gateway refuses to start without EDGETRACE_TOKEN: mutating API calls need it as a bearer token.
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
    ports:
      - "8080:8080"
    volumes:
      - ./deploy/config:/etc/edgetrace:ro
      - jobs:/var/lib/edgetrace

  cell-1-camera:
    <<: *edgetrace
    command: [camera, --config, /etc/edgetrace/cell-1.toml]
  cell-1-detector:
    <<: *edgetrace
    command: [detector, --config, /etc/edgetrace/cell-1.toml]
  cell-1-kinematics:
    <<: *edgetrace
    command: [kinematics, --config, /etc/edgetrace/cell-1.toml]
  cell-1-arm-driver:
    <<: *edgetrace
    command: [arm-driver, --config, /etc/edgetrace/cell-1.toml]

  cell-2-camera:
    <<: *edgetrace
    command: [camera, --config, /etc/edgetrace/cell-2.toml]
  cell-2-detector:
    <<: *edgetrace
    command: [detector, --config, /etc/edgetrace/cell-2.toml]
  cell-2-kinematics:
    <<: *edgetrace
    command: [kinematics, --config, /etc/edgetrace/cell-2.toml]
  cell-2-arm-driver:
    <<: *edgetrace
    command: [arm-driver, --config, /etc/edgetrace/cell-2.toml]

  # Cell 3's arm driver also drives its simulated mobile base.
  cell-3-camera:
    <<: *edgetrace
    command: [camera, --config, /etc/edgetrace/cell-3.toml]
  cell-3-detector:
    <<: *edgetrace
    command: [detector, --config, /etc/edgetrace/cell-3.toml]
  cell-3-kinematics:
    <<: *edgetrace
    command: [kinematics, --config, /etc/edgetrace/cell-3.toml]
  cell-3-arm-driver:
    <<: *edgetrace
    command: [arm-driver, --config, /etc/edgetrace/cell-3.toml]

volumes:
  jobs:
