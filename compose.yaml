# The sgtm service graph: one entry per process. `sgtm up` reads this file natively (it
# interpolates ${VAR:-default} as docker compose does, starts the entries in dependency order,
# waits for each one's liveliness, restarts per `restart`, prefixes logs with the entry name).
# It is valid docker compose too: the image is built from ./Dockerfile and every container
# uses the host network, so the loopback endpoints work unchanged.
#
# Variables: SGTM_BUS (Zenoh endpoint, default tcp/127.0.0.1:7447), SGTM_CELL (key prefix
# sgtm/<cell>/, default "default"), SGTM_RECORD (the MCAP file the recorder writes; `sgtm up`
# sets it to --record, else $SGTM_RECORD, else a new file under runs/), SGTM_TLS (a directory
# of `sgtm certs`: the cell runs on mutual TLS with access control, docs/tls.md; empty: plain
# TCP; `sgtm up` sets it to --tls; under docker compose, mount it). Each is taken from the
# shell's environment first, then a .env beside this file, as docker compose takes them.
# A copy ships in the package (sgtm/data/compose.yaml): copy this file there after editing it.
# Labels: sgtm.role=router marks the router (the first entry); sgtm.service names the
# liveliness token to wait for when it differs from the entry name.
# Profiles: `sim` (the simulated robot and camera, what `sgtm up` starts by default) and `real`
# (`sgtm up --profile real`); the entries without a profile run in both. Under docker compose
# name one: `docker compose --profile sim up`.
name: sgtm

x-sgtm: &sgtm
  image: sgtm:latest
  build: .
  network_mode: host
  environment:
    SGTM_BUS: ${SGTM_BUS:-tcp/127.0.0.1:7447}
    SGTM_CELL: ${SGTM_CELL:-default}
    SGTM_TLS: ${SGTM_TLS:-}
    MUJOCO_GL: ${MUJOCO_GL:-egl}
    SGTM_TORCH_THREADS: ${SGTM_TORCH_THREADS:-1}

services:
  bus:
    <<: *sgtm
    command: ["sgtm", "bus"]
    restart: always
    labels:
      sgtm.role: router

  recorder:
    <<: *sgtm
    # records this cell's keys only: cells that share a bus keep one recording each
    command: ["sgtm", "record", "--out", "${SGTM_RECORD:-runs/recording.mcap}", "--keys", "sgtm/${SGTM_CELL:-default}/**"]
    depends_on: [bus]
    restart: on-failure
    volumes: ["runs:/sgtm/runs"]  # under docker compose, the recordings land on the `runs` volume

  motion:
    <<: *sgtm
    profiles: [sim]
    # the simulated robot: owns the MuJoCo world, publishes its state and ground truth
    command: ["python", "-m", "services.motion", "--backend", "mujoco"]
    depends_on: [bus, recorder]
    restart: on-failure

  sensing:
    <<: *sgtm
    profiles: [sim]
    # the simulated overhead RGB-D camera: renders the motion service's world state
    command: ["python", "-m", "services.sensing", "--source", "mujoco"]
    depends_on: [bus, recorder]
    restart: on-failure

  # --- profile real (`sgtm up --profile real`, docs/real_cell.md): the YuMi and the camera
  # in place of the two above, the same perception and orchestrator. Variables: SGTM_RWS_URL
  # (the controller, default http://192.168.125.1), SGTM_RWS_USER / SGTM_RWS_PASSWORD (its
  # login), SGTM_CAMERA (phoxi or realsense), SGTM_CAMERA_SERIAL, SGTM_GENTL_CTI (the PhoXi's
  # GenTL producer; empty: those in GENICAM_GENTL64_PATH), SGTM_CALIBRATION (what `sgtm
  # calibrate camera` wrote). A reset waits for the operator: `sgtm run` prompts for it.
  motion-yumi:
    <<: *sgtm
    profiles: [real]
    command: ["python", "-m", "services.motion", "--backend", "yumi", "--controller", "${SGTM_RWS_URL:-http://192.168.125.1}",
              "--confirm-reset", "bus"]
    environment:
      SGTM_BUS: ${SGTM_BUS:-tcp/127.0.0.1:7447}
      SGTM_CELL: ${SGTM_CELL:-default}
      SGTM_TLS: ${SGTM_TLS:-}
      SGTM_RWS_USER: ${SGTM_RWS_USER:-}
      SGTM_RWS_PASSWORD: ${SGTM_RWS_PASSWORD:-}
    depends_on: [bus, recorder]
    restart: on-failure
    labels:
      sgtm.service: motion

  sensing-camera:
    <<: *sgtm
    profiles: [real]
    command: ["python", "-m", "services.sensing", "--source", "${SGTM_CAMERA:-phoxi}", "--serial", "${SGTM_CAMERA_SERIAL:-}",
              "--cti", "${SGTM_GENTL_CTI:-}", "--calibration", "${SGTM_CALIBRATION:-calibration.json}"]
    depends_on: [bus, recorder]
    restart: on-failure
    labels:
      sgtm.service: sensing

  tracing:
    <<: *sgtm
    # the analytic multi-hypothesis tracer (no weights)
    command: ["python", "-m", "services.tracing"]
    depends_on: [bus, recorder]
    restart: on-failure

  detection:
    <<: *sgtm
    # endpoints and knots as calibrated scored boxes (weights: services/detection/weights)
    command: ["python", "-m", "services.detection"]
    depends_on: [bus, recorder]
    restart: on-failure

  cagepinch:
    <<: *sgtm
    # the three-member cage-pinch ensemble (weights: services/cagepinch/weights)
    command: ["python", "-m", "services.cagepinch"]
    depends_on: [bus, recorder]
    restart: on-failure

  orchestrator:
    <<: *sgtm
    # the SGTM 2.0 policy: answers RunRollout requests (`sgtm run`, `sgtm bench`)
    command: ["python", "-m", "orchestrator"]
    depends_on:  # motion and sensing of the profile in use (sim or real)
      motion: {condition: service_started, required: false}
      sensing: {condition: service_started, required: false}
      motion-yumi: {condition: service_started, required: false}
      sensing-camera: {condition: service_started, required: false}
      tracing: {condition: service_started}
      detection: {condition: service_started}
      cagepinch: {condition: service_started}
    restart: on-failure

volumes:
  runs: {}
