# vcmrig on containers: the official Zenoh router plus one container per process in client mode.
# The service commands are exactly the ones tests/runtime/test_runtime_stack.py runs without Docker
# (test_compose_commands_work_without_docker substitutes the router endpoint and starts them).
#
#   docker compose up --build        then   docker compose run --rm cli vcmrig move --target 0.005 ...
#
# Real-time note: pin the loop pair to one CPU (cpuset) and give the rest the others; the
# processes also apply sched_setaffinity inside their cpuset and report it at start-up.
x-vcmrig: &vcmrig
  build: .
  image: vcmrig:latest
  restart: unless-stopped
  environment:
    VCMRIG_RIG__ID: rig1
    VCMRIG_ZENOH__CONNECT_TIMEOUT_MS: "10000"
  depends_on:
    router:
      condition: service_started

services:
  router:
    image: eclipse/zenoh:1.10.2          # zenohd; keep the 1.x version in step with eclipse-zenoh
    command: ["-c", "/etc/zenoh/router-docker.json5"]
    volumes:
      - ./config/zenoh:/etc/zenoh:ro
    ports:
      - "127.0.0.1:7447:7447"            # external loggers: vcmrig tap --mode client --connect tcp/127.0.0.1:7447
    restart: unless-stopped

  rig:
    <<: *vcmrig
    command: ["vcmrig", "rig", "--mode", "client", "--connect", "tcp/router:7447"]
    cpuset: "1"
    healthcheck:
      test: ["CMD", "vcmrig", "status", "--role", "rig", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 10s

  controller:
    <<: *vcmrig
    command: ["vcmrig", "controller", "--mode", "client", "--connect", "tcp/router:7447"]
    cpuset: "1"
    healthcheck:
      test: ["CMD", "vcmrig", "status", "--role", "controller", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 10s

  estimator:
    <<: *vcmrig
    command: ["vcmrig", "estimator", "--mode", "client", "--connect", "tcp/router:7447"]
    cpuset: "0"
    healthcheck:
      test: ["CMD", "vcmrig", "status", "--role", "estimator", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 10s

  # the API (issue 4) joins here the same way: ["vcmrig", "api", "--mode", "client", "--connect", "tcp/router:7447"]

  cli:                                   # operator commands: docker compose run --rm cli vcmrig move --target 0.005
    <<: *vcmrig
    restart: "no"
    profiles: ["tools"]
    environment:
      VCMRIG_RIG__ID: rig1
      VCMRIG_ZENOH__MODE: client
      VCMRIG_ZENOH__ROUTER: tcp/router:7447
    command: ["vcmrig", "status"]
