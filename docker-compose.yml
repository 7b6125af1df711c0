# vcmrig on containers: the official Zenoh router plus one container per process of `vcmrig up`
# (rig, controller, estimator, recorder, API + dashboard; the Rerun logger under a profile), all in
# client mode through the router. The commands, environments and health checks are exactly what
# tests/runtime/test_runtime_stack.py::test_router_client_mode_with_the_docker_compose_commands
# starts without Docker (the router endpoint, ports and paths substituted); tests/test_compose.py
# checks statically that every process `vcmrig up` starts and every service the README names is here.
#
#   docker compose up --build             dashboard: http://127.0.0.1:8000 (token: docker compose logs api)
#   docker compose run --rm cli vcmrig move --target 0.005
#   docker compose --profile rerun up     also the Rerun logger (writes /var/lib/vcmrig/live.rrd)
#
# Configuration: the image carries the shipped config/ as package data; every container also layers
# the checkout's config/vcmrig.toml (mounted read-only, VCMRIG_CONFIG), so editing it and
# restarting applies. VCMRIG_<SECTION>__<KEY> variables override single keys.
#
# Real time: the loop pair (rig, controller) runs on cpuset "1", everything else on "0". Inside a
# 1-CPU cpuset runtime.wait = "auto" would resolve to "sleep" (no CPU of its own left over), so the
# rig and controller set VCMRIG_RUNTIME__WAIT=spin. Scheduling groups: a spinning rig hands the CPU
# to the controller with sched_yield() only within one scheduling group (Linux autogroups: one per
# session, see vcmrig.runtime.timing.autogroup; in containers: one CPU cgroup per container).
# Sharing a PID namespace (`pid: service:rig`) would not change that (it merges neither session nor
# cgroup), so the two are not given one: as two containers they are two groups, and each answer can
# wait for the rig's time slice (+30-60 us round trip measured for two sessions on the host). For
# the tightest loop run rig and controller in one container (one session, one cgroup), or on the
# host with `vcmrig up`, and keep the other containers here.
x-env: &env
  VCMRIG_RIG__ID: rig1
  VCMRIG_CONFIG: /etc/vcmrig/vcmrig.toml
  VCMRIG_ZENOH__MODE: client
  VCMRIG_ZENOH__ROUTER: tcp/router:7447
  VCMRIG_ZENOH__CONNECT_TIMEOUT_MS: "10000"

x-vcmrig: &vcmrig
  build: .
  image: vcmrig:latest
  restart: unless-stopped
  volumes:
    - ./config/vcmrig.toml:/etc/vcmrig/vcmrig.toml:ro
  depends_on:
    router:
      condition: service_started

x-health: &health
  interval: 10s
  timeout: 8s
  retries: 3
  start_period: 10s

services:
  router:
    image: eclipse/zenoh:1.10.2          # zenohd; keep the 1.x version in step with eclipse-zenoh
    command: ["-c", "/etc/zenoh/router-docker.json5"]
    volumes:
      - ./config/zenoh:/etc/zenoh:ro
    ports:
      - "127.0.0.1:7447:7447"            # external loggers: vcmrig tap --mode client --connect tcp/127.0.0.1:7447
    cpuset: "0"
    restart: unless-stopped

  rig:
    <<: *vcmrig
    command: ["vcmrig", "rig", "--mode", "client", "--connect", "tcp/router:7447"]
    environment:
      <<: *env
      VCMRIG_RUNTIME__WAIT: spin
    cpuset: "1"
    healthcheck:
      <<: *health
      test: ["CMD", "vcmrig", "status", "--role", "rig", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]

  controller:
    <<: *vcmrig
    command: ["vcmrig", "controller", "--mode", "client", "--connect", "tcp/router:7447"]
    environment:
      <<: *env
      VCMRIG_RUNTIME__WAIT: spin
    cpuset: "1"
    healthcheck:
      <<: *health
      test: ["CMD", "vcmrig", "status", "--role", "controller", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]

  estimator:
    <<: *vcmrig
    command: ["vcmrig", "estimator", "--mode", "client", "--connect", "tcp/router:7447"]
    environment: *env
    cpuset: "0"
    healthcheck:
      <<: *health
      test: ["CMD", "vcmrig", "status", "--role", "estimator", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]

  recorder:                              # every move losslessly in SQLite on the named volume
    <<: *vcmrig
    command: ["vcmrig", "recorder"]
    environment:
      <<: *env
      VCMRIG_RECORDER__DATA_DIR: /var/lib/vcmrig
    volumes:
      - ./config/vcmrig.toml:/etc/vcmrig/vcmrig.toml:ro
      - recordings:/var/lib/vcmrig
    cpuset: "0"
    healthcheck:
      <<: *health
      test: ["CMD", "vcmrig", "alive", "--role", "recorder", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]

  api:                                   # REST + WebSocket + the dashboard built into the image
    <<: *vcmrig
    command: ["vcmrig", "api"]
    environment:
      <<: *env
      VCMRIG_RECORDER__DATA_DIR: /var/lib/vcmrig   # reads the recordings, saves experiment results
      VCMRIG_API__STATIC_DIR: /opt/vcmrig/web/dist
      VCMRIG_API__HOST: 0.0.0.0                    # inside the container; published on loopback only
      VCMRIG_API__PORT: "8000"
      VCMRIG_API__ALLOW_REMOTE: "true"             # the published port arrives from the bridge: token needed
      VCMRIG_API_TOKEN: ${VCMRIG_API_TOKEN:-}      # empty: generated and printed (docker compose logs api)
    volumes:
      - ./config/vcmrig.toml:/etc/vcmrig/vcmrig.toml:ro
      - recordings:/var/lib/vcmrig
    ports:
      - "127.0.0.1:8000:8000"
    cpuset: "0"
    depends_on:
      router:
        condition: service_started
      recorder:
        condition: service_started
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/api/health', timeout=3)"]

  rerun-logger:                          # optional: docker compose --profile rerun up
    <<: *vcmrig
    profiles: ["rerun"]
    command: ["vcmrig", "rerun-logger", "--save", "/var/lib/vcmrig/live.rrd"]
    environment: *env
    volumes:
      - ./config/vcmrig.toml:/etc/vcmrig/vcmrig.toml:ro
      - recordings:/var/lib/vcmrig
    cpuset: "0"
    healthcheck:
      <<: *health
      test: ["CMD", "vcmrig", "alive", "--role", "rerun-logger", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]

  cli:                                   # operator commands: docker compose run --rm cli vcmrig move --target 0.005
    <<: *vcmrig
    restart: "no"
    profiles: ["tools"]
    environment:
      <<: *env
      VCMRIG_RECORDER__DATA_DIR: /var/lib/vcmrig   # `vcmrig config`: the named configurations the API keeps
    volumes:
      - ./config/vcmrig.toml:/etc/vcmrig/vcmrig.toml:ro
      - recordings:/var/lib/vcmrig
    cpuset: "0"
    command: ["vcmrig", "status"]

volumes:
  recordings:                            # SQLite recordings (recorder.data_dir) and experiment results
