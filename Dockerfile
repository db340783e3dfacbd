# Multi-stage build of hrl-server and the hrl CLI. The build stage runs exactly the Makefile's
# steps (`make release` = `make mujoco` + cargo build --release + copy to dist/), so what the
# README's `make` commands do here is what the image does.
FROM rust:1.95-bookworm AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-pip make \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN make release DIST=/out

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --create-home hrl \
 && mkdir -p /data && chown hrl /data
# libmujoco.so sits beside the binaries: they carry an $ORIGIN rpath.
COPY --from=build /out/ /opt/hrl/
COPY configs/ /opt/hrl/configs/
# The pretrained libraries: imported into /data at start (libraries.import_dirs).
COPY assets/libraries/ /opt/hrl/assets/libraries/
ENV HRL__LIBRARIES__IMPORT_DIRS='["/opt/hrl/assets/libraries"]'
USER hrl
EXPOSE 50051
VOLUME ["/data"]
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s \
  CMD ["/opt/hrl/hrl", "--server", "http://127.0.0.1:50051", "health"]
ENTRYPOINT ["/opt/hrl/hrl-server", "--listen", "0.0.0.0:50051", "--data-dir", "/data"]
