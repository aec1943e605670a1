# voxeld on Debian bookworm. Build from the repository root:
#   docker build -f docker/Dockerfile -t voxeld .
# The same install script as the README and CI names every package.
FROM debian:bookworm

WORKDIR /opt/voxeld
COPY scripts/install-deps.sh scripts/install-deps.sh
RUN bash scripts/install-deps.sh && rm -rf /var/lib/apt/lists/*

COPY . .
RUN rm -rf build && bash scripts/build.sh && ln -s /opt/voxeld/build/release/server/voxeld /usr/local/bin/voxeld \
    && ln -s /opt/voxeld/build/release/client/voxeld-client /usr/local/bin/voxeld-client

# Serves model/zoo/cpu_real_roi.ckpt; mount KITTI data and pass --data-root to allow {"path": ...} requests and
# dataset roots of jobs. Job records and artifacts live in the volume, so a new container resumes old jobs.
VOLUME /var/lib/voxeld
EXPOSE 8080
HEALTHCHECK CMD curl -fs http://127.0.0.1:8080/health || exit 1
ENTRYPOINT ["voxeld"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8080", "--state-dir", "/var/lib/voxeld"]
