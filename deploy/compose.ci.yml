# The compose test's variant of docker-compose.yml (scripts/compose_test.py applies it).
#
# Each key given here for a service REPLACES that key of docker-compose.yml (the test merges
# the two itself: docker-compose 1.29, Debian's, would append to `ports` and cannot drop `name`
# or `build`). What changes, and why:
# - images: the offline ones scripts/compose-images.sh builds (the binary `make test` built, and
#   the real zenohd 1.10.2), so nothing is compiled in an image and nothing is pulled;
# - ports: ephemeral host ports ("8080" alone publishes on a free one, `docker-compose port`
#   tells which), so parallel runs never collide; the router's 7447 so the test's own Zenoh
#   clients (the security checks) can reach it as an outside client would;
# - networks: as across a plant network, the gateway and each cell on a network of its own,
#   the router on all of them: a cell reaches only the router. Cell networks are internal
#   (no route out of the Docker host).
# Everything else (commands, config files, secrets, restart policy, the jobs volume, the
# tokens) is the user's docker-compose.yml as it is; the test only points the config volumes
# and the secrets' files at its run folder (its own config copy and fresh certificates).

x-cell-1: &cell-1
  image: edgetrace:ci
  networks: [cell-1]
x-cell-2: &cell-2
  image: edgetrace:ci
  networks: [cell-2]
x-cell-3: &cell-3
  image: edgetrace:ci
  networks: [cell-3]

services:
  router:
    image: edgetrace-zenohd:1.10.2
    ports: ["7447", "7447/udp"]
    networks: [gateway, cell-1, cell-2, cell-3]
  gateway:
    image: edgetrace:ci
    ports: ["8080"]
    networks: [gateway]
  cell-1-camera: *cell-1
  cell-1-detector: *cell-1
  cell-1-kinematics: *cell-1
  cell-1-arm-driver: *cell-1
  cell-2-camera: *cell-2
  cell-2-detector: *cell-2
  cell-2-kinematics: *cell-2
  cell-2-arm-driver: *cell-2
  cell-3-camera: *cell-3
  cell-3-detector: *cell-3
  cell-3-kinematics: *cell-3
  cell-3-arm-driver: *cell-3

networks:
  gateway: {}
  cell-1:
    internal: true
  cell-2:
    internal: true
  cell-3:
    internal: true
