# hippo as a service: the replay server, the learner and any number of actors.
#
#   ./hippo images                                      # build hippo/{replay,learner,actor,python-actor}:local
#   cp deploy/env.example deploy/.env                   # then put a token of your own in it
#   docker-compose -f deploy/docker-compose.yml up -d   # or: docker compose -f ... up -d
#   docker-compose -f deploy/docker-compose.yml up -d --scale actor=3
#   ./hippo status                                      # the learner and replay, from the host
#
# Networks: `backend` is internal (no route out); the learner and replay also sit on `frontend` only so
# that their ports can be published, and they are published on the host's loopback only.
# Same-host actors (`actor`) send episodes over iceoryx2 through the shared `shm` (/dev/shm) and
# /tmp/iceoryx2 volumes; `actor-grpc` shows an actor sending over gRPC, as one on another host would;
# `actor-python` is a Python actor of a Gymnasium environment, over gRPC.
# Every variable below has a default; deploy/.env (see env.example) sets the token and may set the rest.

x-service: &service
  init: true                      # tini as PID 1: signals forwarded, dead children reaped
  restart: unless-stopped
  env_file: ${HIPPO_ENV_FILE:-.env}   # HIPPO_TOKEN, the shared write token (never committed)
  stop_grace_period: 20s

x-actor: &actor
  <<: *service
  image: hippo/actor:${HIPPO_TAG:-local}
  command: ["run"]
  cpus: ${HIPPO_ACTOR_CPUS:-0.5}
  depends_on:
    replay:
      condition: service_healthy
    learner:
      condition: service_healthy
  networks: [backend]

services:
  replay:
    <<: *service
    image: hippo/replay:${HIPPO_TAG:-local}
    command:
      - --listen=0.0.0.0:50051
      - --metrics-listen=0.0.0.0:9091
      - --data-dir=/data/replay
      - --capacity-steps=${HIPPO_REPLAY_CAPACITY_STEPS:-1000000}
      - --min-episodes=${HIPPO_REPLAY_MIN_EPISODES:-10}
      # The rate limiter at the learner config's replay ratio, as `hippo train` keeps it: sampled episodes
      # per inserted one = updates_per_env_step x batch_episodes x horizon (configs/pendulum-rdpg.toml:
      # 0.25 x 16 x 200 = 800). Actors slow to the learner's pace. Set it anew with HIPPO_CONFIG; 0: off.
      - --samples-per-insert=${HIPPO_REPLAY_SAMPLES_PER_INSERT:-800}
      - --spi-tolerance=${HIPPO_REPLAY_SPI_TOLERANCE:-1600}
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    volumes:
      - replay-data:/data         # the fsynced episode log: survives restarts and `down` (not `down -v`)
      - iceoryx2:/tmp/iceoryx2
      - {type: volume, source: shm, target: /dev/shm, volume: {nocopy: true}}
    networks: [backend, frontend]
    ports:
      - "127.0.0.1:${HIPPO_REPLAY_PORT:-50051}:50051"
      - "127.0.0.1:${HIPPO_REPLAY_METRICS_PORT:-9091}:9091"
    healthcheck:
      test: ["CMD", "/usr/local/bin/hippo-health", "127.0.0.1:50051"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 20s

  learner:
    <<: *service
    image: hippo/learner:${HIPPO_TAG:-local}
    command:
      - --listen=0.0.0.0:50052
      - --metrics-listen=0.0.0.0:9090
      - --replay=http://replay:50051
      - --run-dir=/data/runs/learner
      - --config=${HIPPO_CONFIG:-configs/pendulum-rdpg.toml}
      - --set=run.torch_threads=${HIPPO_TORCH_THREADS:-2}
      - --set=run.publish_every_updates=${HIPPO_PUBLISH_EVERY_UPDATES:-50}
      - --set=run.checkpoint_every_env_steps=${HIPPO_CHECKPOINT_EVERY_ENV_STEPS:-2000}
      - --set=run.eval_every_env_steps=${HIPPO_EVAL_EVERY_ENV_STEPS:-4000}
      - --device=cpu
    environment:
      RUST_LOG: ${RUST_LOG:-info}
      OMP_NUM_THREADS: ${HIPPO_TORCH_THREADS:-2}   # libtorch's intra-op threads in this container
    # When the cores are contended, the learner weighs 4 times an actor (1024, docker's default): the
    # updates set the pace of everything else.
    cpu_shares: 4096
    depends_on:
      replay:
        condition: service_healthy
    volumes:
      - learner-runs:/data        # checkpoints, eval.csv, learning_curve.png, TensorBoard events
    networks: [backend, frontend]
    ports:
      - "127.0.0.1:${HIPPO_LEARNER_PORT:-50052}:50052"
      - "127.0.0.1:${HIPPO_METRICS_PORT:-9090}:9090"
    healthcheck:
      test: ["CMD", "/usr/local/bin/hippo-health", "127.0.0.1:50052"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 30s

  actor:
    <<: *actor
    environment:
      RUST_LOG: ${RUST_LOG:-info}
      HIPPO_TASK: ${HIPPO_TASK:-pendulum}
      HIPPO_TRANSPORT: ipc
      HIPPO_REPLAY_URL: http://replay:50051
      HIPPO_LEARNER_URL: http://learner:50052
    volumes:
      - iceoryx2:/tmp/iceoryx2
      - {type: volume, source: shm, target: /dev/shm, volume: {nocopy: true}}

  actor-grpc:
    <<: *actor
    environment:
      RUST_LOG: ${RUST_LOG:-info}
      HIPPO_TASK: ${HIPPO_TASK:-pendulum}
      HIPPO_TRANSPORT: grpc
      HIPPO_REPLAY_URL: http://replay:50051
      HIPPO_LEARNER_URL: http://learner:50052

  # Any Gymnasium environment as an actor (python -m hippo.actor, gRPC), here hippo's own pendulum as a
  # Gymnasium environment; scales like the others (--scale actor-python=N). HIPPO_GYM_ENV names another
  # id of the image's packages (for an [episode] learner config, one of its shape).
  actor-python:
    <<: *actor
    image: hippo/python-actor:${HIPPO_TAG:-local}
    command: ["--env", "${HIPPO_GYM_ENV:-hippo/Pendulum-v0}"]
    environment:
      HIPPO_REPLAY_URL: http://replay:50051
      HIPPO_LEARNER_URL: http://learner:50052

networks:
  backend:
    internal: true
  frontend: {}

volumes:
  replay-data: {}
  learner-runs: {}
  iceoryx2: {}
  # iceoryx2's shared memory, one tmpfs mounted at /dev/shm in replay and in every same-host actor: it
  # outlives a restart of any of them (a container's own /dev/shm is made anew when it restarts, and
  # actors holding the old one could never reach a restarted replay). About 21 MB per same-host actor;
  # an actor past the size dies of SIGBUS (exit 135). Mounted with `nocopy`: otherwise Docker may copy the
  # image's /dev/shm (root's, mode 0755) onto the empty volume, and iceoryx2, running as the images'
  # unprivileged user, could then make no node ("UnableToGenerateUniqueNodeId").
  shm:
    driver_opts:
      type: tmpfs
      device: tmpfs
      o: "size=${HIPPO_SHM_SIZE:-2g},mode=1777"
