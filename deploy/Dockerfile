# ccbetad in a container, from Debian 12's packages only. From the
# repository's top folder:
#   podman build -f deploy/Dockerfile --build-arg CCBETA_REVISION=$(git rev-parse --short=12 HEAD) -t ccbeta .
#   podman run -d -p 127.0.0.1:50051:50051 -v ccbeta-data:/var/lib/ccbeta ccbeta
# (docker build and docker run take the same arguments). deploy/container-test.sh
# builds it with buildah, starts ccbetad from the image and talks to it; its
# last result is in docs/DEPLOY.md.
#
# In a container the server must listen on the container's network, so the
# port is published on the host's loopback only (-p 127.0.0.1:...) unless the
# server authenticates its callers. For anything wider, serve TLS and ask for
# tokens (docs/SECURITY.md): mount the certificate, its key and the token
# file read-only, and add the flags after the image name (they follow the
# ENTRYPOINT's):
#   podman run -d -p 50051:50051 -v ccbeta-data:/var/lib/ccbeta \
#     -v /etc/ccbeta/secrets:/etc/ccbeta/secrets:ro ccbeta \
#     --tls_cert=/etc/ccbeta/secrets/server.pem --tls_key=/etc/ccbeta/secrets/server.key \
#     --tokens=/etc/ccbeta/secrets/tokens
# The secrets must be readable by the image's user, ccbeta; clients then use
# TLS and a bearer token (ccbeta --tls_ca=ca.pem --token_file=F ...).

# Build: only what compiling needs (install-deps.sh --build-only: no
# browser, no Redis, no test frameworks), only what is shipped, made into
# the Debian packages.
FROM debian:12 AS build
# The tree comes without its .git (.dockerignore); its revision is given.
ARG CCBETA_REVISION=unknown
WORKDIR /src
COPY . .
RUN deploy/install-deps.sh --build-only && \
    cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
          -DCCBETA_BUILD_TESTS=OFF -DCCBETA_BUILD_BENCHMARKS=OFF >/dev/null && \
    CCBETA_REVISION="$CCBETA_REVISION" cmake --build build -j"$(nproc)" && \
    (cd build && cpack -G DEB -B /packages >/dev/null)

# Run: the package installed with apt, so the libraries are the ones
# dpkg-shlibdeps found in the binaries (its Depends), never a list kept by
# hand; its postinst makes the ccbeta user.
FROM debian:12
COPY --from=build /packages/ccbeta_*.deb /tmp/
RUN apt-get update -qq && \
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends /tmp/ccbeta_*.deb && \
    rm -rf /var/lib/apt/lists/* /tmp/ccbeta_*.deb && \
    install -d -o ccbeta -g ccbeta -m 0750 /var/lib/ccbeta /var/lib/ccbeta/backups
USER ccbeta
VOLUME /var/lib/ccbeta
EXPOSE 50051
ENTRYPOINT ["/usr/bin/ccbetad", "--listen=0.0.0.0:50051", "--db=/var/lib/ccbeta/ccbeta.db", \
            "--backup_dir=/var/lib/ccbeta/backups"]
HEALTHCHECK --interval=30s --timeout=5s CMD ["/usr/bin/ccbeta", "--server=127.0.0.1:50051", "health"]
