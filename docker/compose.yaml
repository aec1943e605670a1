# The usual deployment: the server, its state in a named volume, KITTI data mounted read-only and allowed as a
# data root, the API key from the environment (VOXELD_API_KEY=... docker compose -f docker/compose.yaml up -d).
# The image is docker/Dockerfile's runtime stage; podman-compose reads this file as well.
services:
  voxeld:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: voxeld:latest
    restart: unless-stopped
    environment:
      VOXELD_API_KEY: ${VOXELD_API_KEY:?set VOXELD_API_KEY to the key clients send as 'Authorization: Bearer'}
    command: ["serve", "--host", "0.0.0.0", "--port", "8080", "--state-dir", "/var/lib/voxeld",
              "--model-dir", "/opt/voxeld/model/zoo", "--data-root", "/data/kitti"]
    ports:
      - "127.0.0.1:8080:8080"
    volumes:
      - voxeld-state:/var/lib/voxeld
      - ${KITTI_DIR:-../../shared/kitti}:/data/kitti:ro
    stop_grace_period: 60s   # SIGTERM: running jobs checkpoint before they stop
volumes:
  voxeld-state:
