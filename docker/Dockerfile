# voxeld on Debian bookworm. Build from the repository root:
#   docker build -f docker/Dockerfile -t voxeld .
# The same install script as the README and CI names every package.
FROM debian:bookworm

WORKDIR /opt/voxeld
COPY scripts/install-deps.sh scripts/install-deps.sh
RUN bash scripts/install-deps.sh && rm -rf /var/lib/apt/lists/*

COPY . .
RUN rm -rf build && bash scripts/build.sh && ln -s /opt/voxeld/build/release/server/voxeld /usr/local/bin/voxeld

ENTRYPOINT ["voxeld"]
CMD ["--help"]
