# ccbetad in a container. Build from the repository's top folder:
#   docker build -f deploy/Dockerfile -t ccbeta .
#   docker run -d -p 127.0.0.1:50051:50051 -v ccbeta-data:/var/lib/ccbeta ccbeta
# Everything comes from Debian 12's packages, as on a bare machine.
FROM debian:12 AS build
WORKDIR /src
COPY . .
RUN deploy/install-deps.sh && deploy/build.sh normal && \
    DESTDIR=/stage cmake --install build --prefix /usr

FROM debian:12
RUN apt-get update -qq && \
    apt-get install -y -qq --no-install-recommends \
      libgrpc++1.51 libprotobuf32 libsqlite3-0 libsystemd0 libabsl20220623 && \
    rm -rf /var/lib/apt/lists/* && \
    useradd --system --home-dir /var/lib/ccbeta --create-home ccbeta
COPY --from=build /stage/ /
USER ccbeta
VOLUME /var/lib/ccbeta
EXPOSE 50051
# In a container the port must face the container's network; publish it on
# the host's loopback only (-p 127.0.0.1:50051:50051): nothing is
# authenticated yet.
ENTRYPOINT ["/usr/bin/ccbetad", "--listen=0.0.0.0:50051", "--db=/var/lib/ccbeta/ccbeta.db"]
HEALTHCHECK --interval=30s --timeout=5s CMD ["/usr/bin/ccbeta", "--server=127.0.0.1:50051", "health"]
