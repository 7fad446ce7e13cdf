# The compose test's router: the real zenohd (crates.io, the version the services use) on the
# offline Debian base. scripts/compose-images.sh builds it; production uses eclipse/zenoh.
# It runs as root, as eclipse/zenoh does: its key (/run/secrets/router.key, mode 0600, owned by
# the edgetrace containers' uid 10001 when made with --key-owner 10001) is readable to it.
ARG BASE
FROM ${BASE}
COPY zenohd /usr/local/bin/zenohd
EXPOSE 7447
ENTRYPOINT ["/usr/local/bin/zenohd"]
