# A secured deployment on containers (README "Securing a deployment"), layered over
# docker-compose.yml: every process authenticates to the router as its own identity (Zenoh
# user/password) and the router enforces the access control vcmrig generates (only the controller
# may put controller/command, only the rig rig/state, ...; default deny).
#
#   vcmrig credentials init ./credentials --zenohd-dictionary /run/secrets/zenoh_dictionary
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up --build
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml run --rm cli vcmrig move --target 0.005
#
# Each container gets only its own password, as a compose secret (/run/secrets/<name>: a read-only
# bind mount of the host file, which `vcmrig credentials init` writes with mode 0600; the images run
# as root); the router gets the dictionary and zenohd.json5 (router-docker.json5 + the dictionary
# path + the generated access_control). The health checks of rig, controller and estimator become
# liveliness checks (`vcmrig alive`): a process's own identity may query liveliness but not the
# request queryables. An external logger on the published router port needs the logger identity
# (read-only): VCMRIG_ZENOH__AUTH__ENABLED=true VCMRIG_ZENOH__AUTH__USER=logger
# VCMRIG_ZENOH__AUTH__PASSWORD_FILE=credentials/logger.password vcmrig tap --mode client --connect tcp/127.0.0.1:7447
# tests/test_compose.py checks this file against docker-compose.yml and the credentials' names.
services:
  router:
    command: ["-c", "/run/secrets/zenohd_config"]
    secrets: [zenohd_config, zenoh_dictionary]

  rig:
    environment:
      VCMRIG_ZENOH__AUTH__ENABLED: "true"
      VCMRIG_ZENOH__AUTH__USER: rig
      VCMRIG_ZENOH__AUTH__PASSWORD_FILE: /run/secrets/rig_password
    secrets: [rig_password]
    healthcheck:
      test: ["CMD", "vcmrig", "alive", "--role", "rig", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]

  controller:
    environment:
      VCMRIG_ZENOH__AUTH__ENABLED: "true"
      VCMRIG_ZENOH__AUTH__USER: controller
      VCMRIG_ZENOH__AUTH__PASSWORD_FILE: /run/secrets/controller_password
    secrets: [controller_password]
    healthcheck:
      test: ["CMD", "vcmrig", "alive", "--role", "controller", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]

  estimator:
    environment:
      VCMRIG_ZENOH__AUTH__ENABLED: "true"
      VCMRIG_ZENOH__AUTH__USER: estimator
      VCMRIG_ZENOH__AUTH__PASSWORD_FILE: /run/secrets/estimator_password
    secrets: [estimator_password]
    healthcheck:
      test: ["CMD", "vcmrig", "alive", "--role", "estimator", "--mode", "client", "--connect", "tcp/router:7447", "--timeout", "2"]

  recorder:
    environment:
      VCMRIG_ZENOH__AUTH__ENABLED: "true"
      VCMRIG_ZENOH__AUTH__USER: recorder
      VCMRIG_ZENOH__AUTH__PASSWORD_FILE: /run/secrets/recorder_password
    secrets: [recorder_password]

  api:
    environment:
      VCMRIG_ZENOH__AUTH__ENABLED: "true"
      VCMRIG_ZENOH__AUTH__USER: api
      VCMRIG_ZENOH__AUTH__PASSWORD_FILE: /run/secrets/api_password
    secrets: [api_password]

  rerun-logger:
    environment:
      VCMRIG_ZENOH__AUTH__ENABLED: "true"
      VCMRIG_ZENOH__AUTH__USER: rerun-logger
      VCMRIG_ZENOH__AUTH__PASSWORD_FILE: /run/secrets/rerun-logger_password
    secrets: [rerun-logger_password]

  cli:
    environment:
      VCMRIG_ZENOH__AUTH__ENABLED: "true"
      VCMRIG_ZENOH__AUTH__USER: operator
      VCMRIG_ZENOH__AUTH__PASSWORD_FILE: /run/secrets/operator_password
    secrets: [operator_password]

secrets:
  zenohd_config:
    file: ./credentials/zenohd.json5
  zenoh_dictionary:
    file: ./credentials/dictionary.txt
  rig_password:
    file: ./credentials/rig.password
  controller_password:
    file: ./credentials/controller.password
  estimator_password:
    file: ./credentials/estimator.password
  recorder_password:
    file: ./credentials/recorder.password
  api_password:
    file: ./credentials/api.password
  rerun-logger_password:
    file: ./credentials/rerun-logger.password
  operator_password:
    file: ./credentials/operator.password
