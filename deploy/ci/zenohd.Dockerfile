# The compose test's router: the real zenohd (crates.io, the version the services use) on the
# offline Debian base. scripts/compose-images.sh builds it; production uses eclipse/zenoh.
ARG BASE
FROM ${BASE}
COPY zenohd /usr/local/bin/zenohd
EXPOSE 7447
ENTRYPOINT ["/usr/local/bin/zenohd"]
