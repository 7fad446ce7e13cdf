# The compose test's edgetrace image: the binary `make test` built and the shared libraries it
# loads (its ldd closure, collected by scripts/compose-images.sh) on the offline Debian base.
# Same entrypoint, user (uid 10001, the owner of the keys `edgetrace certs --key-owner 10001`
# makes) and job store as deploy/Dockerfile, which production builds from source.
ARG BASE
FROM ${BASE}
RUN groupadd --system --gid 10001 edgetrace \
    && useradd --system --uid 10001 --gid 10001 --home-dir /var/lib/edgetrace \
       --shell /usr/sbin/nologin edgetrace \
    && mkdir -p /var/lib/edgetrace /etc/edgetrace \
    && chown edgetrace:edgetrace /var/lib/edgetrace
COPY lib/ /opt/edgetrace/lib/
ENV LD_LIBRARY_PATH=/opt/edgetrace/lib
COPY edgetrace /usr/local/bin/edgetrace
USER edgetrace
WORKDIR /var/lib/edgetrace
ENV RUST_LOG=info,zenoh=warn
EXPOSE 8080
ENTRYPOINT ["edgetrace"]
CMD ["--help"]
