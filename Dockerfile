# hrl-server and the hrl CLI. Where the runtime stage takes its binaries from is a build
# argument:
#   BINARIES=build     (default) compiled in the build stage, which runs exactly the Makefile's
#                      steps (`make release` = `make mujoco` + cargo build --release + copy);
#                      needs the rust image from a registry.
#   BINARIES=prebuilt  the dist/ of a `make release` run on the host (Debian 12, like the
#                      image): what scripts/image-test.sh builds where no registry is reachable.
# Either way the runtime stage below is the one image users run.
ARG BINARIES=build

FROM rust:1.95-bookworm AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-pip make \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN make release DIST=/out

FROM scratch AS prebuilt
COPY dist/ /out/

FROM ${BINARIES} AS binaries

FROM debian:bookworm-slim AS runtime
# Mesa's EGL: RenderEnvironment renders headless (llvmpipe without a GPU; a GPU's own EGL, where
# the container runtime passes one in, is used before it).
# (Mesa's llvmpipe needs LLVM: about 220 MB installed, libllvm15 and libicu72 most of it.)
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri \
 && apt-get clean \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin /var/cache/apt/archives/*.deb \
 && useradd --system --uid 10001 --create-home hrl \
 && mkdir -p /data && chown hrl /data
# libmujoco.so sits beside the binaries: they carry an $ORIGIN rpath.
COPY --from=binaries /out/ /opt/hrl/
COPY configs/ /opt/hrl/configs/
# The pretrained libraries: imported into /data at start (libraries.import_dirs).
COPY assets/libraries/ /opt/hrl/assets/libraries/
# Settings as environment variables, so that `-e` changes them (HRL__* is the server's config
# layer; HRL_SERVER is where the CLI, and so the health check, connects).
ENV HRL__LIBRARIES__IMPORT_DIRS='["/opt/hrl/assets/libraries"]' \
    HRL__SERVER__LISTEN=0.0.0.0:50051 \
    HRL__SERVER__DATA_DIR=/data \
    HRL_SERVER=http://127.0.0.1:50051
USER hrl
EXPOSE 50051
VOLUME ["/data"]
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s CMD ["/opt/hrl/hrl", "health"]
ENTRYPOINT ["/opt/hrl/hrl-server"]
