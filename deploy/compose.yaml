# hrl-server for a small lab: `docker compose -f deploy/compose.yaml up -d` (or podman-compose).
#
# Before the first start, beside this file:
#   secrets/hrl-token   one line, the bearer token clients send (hrl --token-file, HRL_TOKEN)
#   tls/server.pem      the server's certificate chain, tls/server.key its private key, and
#   tls/ca.pem          the CA that signed it (for the health check; clients need it too)
# The image: `docker build -t hrl-server .` in the repository (README "Docker").
name: hrl
services:
  hrl-server:
    image: hrl-server:latest
    build:
      context: ..
      dockerfile: Dockerfile
    restart: unless-stopped
    ports:
      - "50051:50051"          # gRPC over TLS, bearer token on every call but health
      - "127.0.0.1:9464:9464"  # Prometheus text at /metrics: no auth, so loopback only
    volumes:
      - hrl-data:/data         # SQLite, libraries, graphs, checkpoints: all the state
      - ./tls:/run/tls:ro
    secrets:
      - hrl-token
    environment:
      HRL__AUTH__TOKEN_FILE: /run/secrets/hrl-token
      HRL__TLS__CERT_FILE: /run/tls/server.pem
      HRL__TLS__KEY_FILE: /run/tls/server.key
      HRL__METRICS__LISTEN: 0.0.0.0:9464
      HRL__SERVER__SHUTDOWN_GRACE_SECS: "30"
      RUST_LOG: info
    # Health is exempt from the token; with TLS on, the check must speak TLS too.
    healthcheck:
      test: ["CMD", "/opt/hrl/hrl", "--server", "https://localhost:50051",
             "--ca-file", "/run/tls/ca.pem", "health"]
      interval: 10s
      timeout: 3s
      start_period: 10s
      retries: 3
    # Longer than the server's own grace, so SIGTERM drains before SIGKILL.
    stop_grace_period: 40s

secrets:
  hrl-token:
    file: ./secrets/hrl-token

volumes:
  hrl-data: {}
