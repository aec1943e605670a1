# voxeld on Debian bookworm, in two stages: the build stage has the toolchain and every -dev package and runs
# scripts/build.sh; the runtime stage has only the shared libraries the binaries load, the two binaries and
# model/zoo, and runs as an unprivileged user. Both stages name their packages through scripts/install-deps.sh.
# Build from the repository root (scripts/test-container.sh does it with podman, and checks the image):
#   podman build --isolation chroot --format docker -f docker/Dockerfile -t voxeld .
#   docker build -f docker/Dockerfile -t voxeld .

FROM debian:bookworm AS build
WORKDIR /src
COPY scripts/install-deps.sh scripts/install-deps.sh
RUN bash scripts/install-deps.sh && rm -rf /var/lib/apt/lists/*
COPY . .
# ccache from a build-time volume when one is mounted at /ccache (scripts/test-container.sh mounts the host's);
# without it the build simply compiles everything.
ENV CCACHE_DIR=/ccache
RUN rm -rf build && bash scripts/build.sh -DVOXELD_BUILD_TESTS=OFF -DVOXELD_BUILD_BENCH=OFF \
    && strip build/release/server/voxeld build/release/server/voxeld-core build/release/client/voxeld-client

FROM debian:bookworm AS runtime
COPY scripts/install-deps.sh /tmp/install-deps.sh
RUN bash /tmp/install-deps.sh --runtime && rm -rf /var/lib/apt/lists/* /tmp/install-deps.sh \
    && useradd --system --uid 10001 --home-dir /var/lib/voxeld --shell /usr/sbin/nologin voxeld \
    && mkdir -p /var/lib/voxeld && chown voxeld:voxeld /var/lib/voxeld
COPY --from=build /src/build/release/server/voxeld /src/build/release/server/voxeld-core \
     /src/build/release/client/voxeld-client /usr/local/bin/
COPY model/zoo /opt/voxeld/model/zoo
# The served model and the directory POST /v1/models/load names checkpoints from.
ENV VOXELD_MODEL=/opt/voxeld/model/zoo/cpu_real_roi_pair.ckpt
# Job records (SQLite) and job artifacts: a volume, so a new container finds and resumes the old jobs.
VOLUME /var/lib/voxeld
USER voxeld
WORKDIR /var/lib/voxeld
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
    CMD ["voxeld-client", "--url", "http://127.0.0.1:8080", "health"]
ENTRYPOINT ["voxeld"]
# Mount KITTI data read-only and add --data-root for {"path": ...} requests and dataset roots of jobs.
# A replica of a cluster: VOXELD_JOBS_DB=postgresql://... (or --jobs-db) and /var/lib/voxeld on a shared volume
# (docs/cluster.md; docker/kubernetes.yaml deploys N of them).
CMD ["serve", "--host", "0.0.0.0", "--port", "8080", "--state-dir", "/var/lib/voxeld", \
     "--model-dir", "/opt/voxeld/model/zoo"]
