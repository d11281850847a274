# The APBR server image (deploy/README.md): build on Debian 12 with the project's own install
# script, then a slim runtime with only the libraries apbr-server loads and EGL for both GPUs
# (NVIDIA's driver, mounted by the NVIDIA container toolkit) and CPUs (Mesa llvmpipe).
#
#   docker build -f deploy/Dockerfile -t apbr-server .
#   docker run --rm -p 8080:8080 apbr-server                                    # CPU, llvmpipe
#   docker run --rm --gpus all -e NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility \
#              -p 8080:8080 -v /data/stores:/data:ro apbr-server                # NVIDIA GPU
#
# tests/deploy checks this file: a Dockerfile linter, and that every shared library of the built
# apbr-server comes from a package of the runtime stage's list below.

# --- web client: the bundled browser client (client-web/dist) --------------------------------
FROM debian:12 AS web
RUN apt-get update -qq \
 && apt-get install -y -qq --no-install-recommends nodejs npm ca-certificates \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY config/tf config/tf
COPY client-web/package.json client-web/package-lock.json client-web/
WORKDIR /src/client-web
RUN npm ci --no-audit --no-fund
COPY client-web/ ./
RUN npm run build

# --- build: the release build, exactly as deploy/build.sh does it ------------------------------
FROM debian:12 AS build
# As root install-deps.sh runs apt-get itself; --build-only installs what compiles the two programs
# and nothing the tests, benchmarks or the browser use (the web stage above builds the client).
# Copied alone first so that the package layer survives source edits.
WORKDIR /src
COPY deploy/install-deps.sh deploy/install-deps.sh
RUN ./deploy/install-deps.sh --build-only \
 && rm -rf /var/lib/apt/lists/*
COPY . .
RUN cmake -S . -B /build -G Ninja -DCMAKE_BUILD_TYPE=Release -DAPBR_BUILD_TESTS=OFF -DAPBR_BUILD_BENCH=OFF \
          -DAPBR_WEB_CLIENT=OFF \
 && cmake --build /build --target apbr-server apbr \
 && install -D -m 0755 /build/server/apbr-server /out/bin/apbr-server \
 && install -D -m 0755 /build/tools/apbr/apbr /out/bin/apbr

# --- runtime ---------------------------------------------------------------------------------
FROM debian:12-slim AS runtime
# The runtime packages: one per library that apbr-server or apbr links (their own dependencies
# come with them), plus what is loaded at run time and so invisible to ldd:
#   libegl1 libgl1 libopengl0  GLVND: libEGL/libOpenGL dispatch to the vendor that EGL enumerates
#   libegl-mesa0               Mesa's EGL vendor (/usr/share/glvnd/egl_vendor.d/50_mesa.json)
#   libgl1-mesa-dri libgbm1    llvmpipe (swrast_dri.so) for the CPU fallback, surfaceless EGL
# NVIDIA's EGL vendor (libEGL_nvidia.so.0 and /usr/share/glvnd/egl_vendor.d/10_nvidia.json) is
# not installed here: the NVIDIA container toolkit mounts the host driver's files when the
# container asks for the "graphics" capability, and GLVND then prefers it (10_ before 50_).
# Keep this list in one RUN line between the markers: tests/deploy reads it.
# apbr-runtime-packages-begin
RUN apt-get update -qq \
 && apt-get install -y -qq --no-install-recommends \
      libstdc++6 libgcc-s1 libc6 \
      libopenimageio2.4 libepoxy0 libblosc1 libturbojpeg0 libspdlog1.10 libfmt9 \
      libniftiio2 libhdf5-103-1 libassimp5 libembree3-3 libtbb12 libhwy1 zlib1g libdeflate0 libssl3 \
      libegl1 libgl1 libopengl0 libegl-mesa0 libgl1-mesa-dri libgbm1 \
      ca-certificates \
 && rm -rf /var/lib/apt/lists/*
# apbr-runtime-packages-end

# The NVIDIA container toolkit reads these: "graphics" mounts the EGL/GL driver libraries that
# headless EGL needs, "compute" and "utility" the CUDA driver and nvidia-smi.
ENV NVIDIA_VISIBLE_DEVICES=all \
    NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility \
    XDG_CACHE_HOME=/var/cache/apbr

# A fixed, unprivileged user: the image never runs as root, and datasets mounted read-only need
# only be world- or group-readable.
RUN groupadd --system --gid 10001 apbr \
 && useradd --system --uid 10001 --gid apbr --home-dir /var/cache/apbr --shell /usr/sbin/nologin apbr \
 && install -d -o apbr -g apbr /var/cache/apbr /data

COPY --from=build /out/bin/ /usr/local/bin/
COPY --from=web /src/client-web/dist/ /usr/share/apbr/client-web/
COPY config/server.json /etc/apbr/server.json

USER 10001:10001
WORKDIR /var/cache/apbr
EXPOSE 8080
# The flags turn the repository's config/server.json (loopback, a source-tree client path) into a
# container's: every interface, the client installed above. Without a data root the server makes
# its small sample scene in XDG_CACHE_HOME on first start; mount stores and add
# "--data-root /data", or mount a whole config over /etc/apbr/server.json as deploy/k8s does.
ENTRYPOINT ["/usr/local/bin/apbr-server"]
CMD ["--config", "/etc/apbr/server.json", "--bind", "0.0.0.0", "--static-root", "/usr/share/apbr/client-web"]
