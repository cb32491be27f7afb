# The edgefleet multi-robot demo on a secured Zenoh network: `docker compose up` (docs/deployment.md).
#
# A one-shot `certs` service creates the CA and one certificate per program into the `certs` volume
# (never into the image or the repository; an existing CA is kept), then a Zenoh router (zenohd, with
# deploy/zenoh/router-mtls.json5: mutual TLS, access control, default deny), the edge and robots r1-r4,
# each with its own identity. Multicast scouting is off everywhere: every link is the explicit
# tls/router:7447 endpoint. Robots need only the router: without an edge they wait, holding still.
# `docker compose --profile viewer up --scale edge=0` runs the edge with its Rerun web viewer instead.
#
# Checked by tests/e2e/test_compose.py (mounts, commands, endpoints, certificate names); not run on the
# development machines, which have no Docker engine.

name: edgefleet

x-edgefleet: &edgefleet
  image: edgefleet:latest
  build:
    context: .
    dockerfile: deploy/Dockerfile
  restart: unless-stopped
  networks: [fleet]
  volumes:
    - certs:/certs:ro
    - ./deploy/zenoh:/zenoh:ro
  depends_on:
    router:
      condition: service_healthy
  healthcheck:
    # the router's TLS port is reachable from here (the programs themselves log their state)
    test: ["CMD", "python", "-c", "import socket; socket.create_connection(('router', 7447), 2).close()"]
    interval: 10s
    timeout: 3s
    retries: 3
    start_period: 20s

services:
  certs:
    image: edgefleet:latest
    build:
      context: .
      dockerfile: deploy/Dockerfile
    restart: "no"
    network_mode: none
    volumes:
      - certs:/certs
    command: ["certs", "--out", "/certs", "--robots", "r1,r2,r3,r4", "--fleet", "demo"]

  router:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    networks: [fleet]
    command: ["-c", "/zenoh/router-mtls.json5"]
    volumes:
      - ./deploy/zenoh:/zenoh:ro
      - certs:/certs:ro
    ports:
      - "127.0.0.1:7447:7447"  # tls only; for clients on this host (an `edgefleet` client identity)
    depends_on:
      certs:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447 || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 5s

  edge:
    <<: *edgefleet
    command:
      - edge
      - --scenario
      - /app/scenarios/warehouse-small.toml
      - --fleet
      - demo
      - --edge-id
      - edge-1
      - --connect
      - tls/router:7447
      - --config
      - /zenoh/client-mtls.json5
      - --identity
      - edge-1
      - --tls-dir
      - /certs

  r1:
    <<: *edgefleet
    command: [robot, --id, r1, --scenario, /app/scenarios/warehouse-small.toml, --fleet, demo,
              --others-from, edge, --connect, tls/router:7447, --config, /zenoh/client-mtls.json5,
              --identity, r1, --tls-dir, /certs]

  r2:
    <<: *edgefleet
    command: [robot, --id, r2, --scenario, /app/scenarios/warehouse-small.toml, --fleet, demo,
              --others-from, edge, --connect, tls/router:7447, --config, /zenoh/client-mtls.json5,
              --identity, r2, --tls-dir, /certs]

  r3:
    <<: *edgefleet
    command: [robot, --id, r3, --scenario, /app/scenarios/warehouse-small.toml, --fleet, demo,
              --others-from, edge, --connect, tls/router:7447, --config, /zenoh/client-mtls.json5,
              --identity, r3, --tls-dir, /certs]

  r4:
    <<: *edgefleet
    command: [robot, --id, r4, --scenario, /app/scenarios/warehouse-small.toml, --fleet, demo,
              --others-from, edge, --connect, tls/router:7447, --config, /zenoh/client-mtls.json5,
              --identity, r4, --tls-dir, /certs]

  # The edge with its Rerun web viewer (http://localhost:9090): the same edge, so run it instead of the
  # plain one: `docker compose --profile viewer up --scale edge=0` (one edge identity, one planner).
  edge-viewer:
    <<: *edgefleet
    profiles: [viewer]
    ports:
      - "127.0.0.1:9090:9090"  # Rerun web viewer
      - "127.0.0.1:9876:9876"  # its gRPC data stream
    command:
      - edge
      - --scenario
      - /app/scenarios/warehouse-small.toml
      - --fleet
      - demo
      - --edge-id
      - edge-1
      - --rerun
      - serve
      - --connect
      - tls/router:7447
      - --config
      - /zenoh/client-mtls.json5
      - --identity
      - edge-1
      - --tls-dir
      - /certs

networks:
  fleet: {}

volumes:
  certs: {}
