# hippo on Docker Swarm: the same images, roles and settings as docker-compose.yml, as a stack.
#
#   ./hippo images                                      # on every node, or push them to your registry
#                                                       # and set HIPPO_REGISTRY=registry.example.com/
#   cp deploy/env.example deploy/.env                   # then put a token of your own in it
#   docker swarm init                                   # once, if this engine is not in a swarm yet
#   set -a; . deploy/.env; set +a                       # stack deploy reads variables from the shell only
#   docker stack deploy -c deploy/stack.yml hippo
#   docker service scale hippo_actor=3 hippo_actor-grpc=2
#   ./hippo status                                      # through the published ports
#   docker stack rm hippo
#
# Placement: replay, the learner and the iceoryx2 actors (`actor`) run on a manager node. Replay's log
# and the learner's checkpoints are on volumes local to the node that runs them, and iceoryx2 needs
# replay's shared memory (the `shm` tmpfs volume) on the same node. gRPC actors (`actor-grpc`) run
# anywhere. With more than one manager, give the node a label and constrain these three to it instead.
# Networking needs no IPVS (kernels without ip_vs, this project's CI host among them, cannot run swarm's
# virtual IPs and routing mesh): services resolve by DNS round robin (endpoint_mode: dnsrr) and replay's
# and the learner's ports are published in host mode, on the node that runs them, on all its addresses
# (a stack cannot publish on loopback only): writes need the token, and links that leave a host should
# carry TLS (docs/service.md).
# Swarm has no start order (depends_on): actors and the learner retry replay and the learner until they
# answer. Every variable has the default it has in docker-compose.yml.
version: "3.8"

x-service: &service
  init: true                      # tini as PID 1: signals forwarded, dead children reaped
  env_file: ${HIPPO_ENV_FILE:-.env}   # HIPPO_TOKEN, the shared write token (never committed)
  stop_grace_period: 20s

x-on-manager: &on-manager
  endpoint_mode: dnsrr
  restart_policy:
    condition: any
    delay: 2s
  placement:
    constraints: [node.role == manager]

services:
  replay:
    <<: *service
    image: ${HIPPO_REGISTRY:-}hippo/replay:${HIPPO_TAG:-local}
    command:
      - --listen=0.0.0.0:50051
      - --metrics-listen=0.0.0.0:9091
      - --data-dir=/data/replay
      - --capacity-steps=${HIPPO_REPLAY_CAPACITY_STEPS:-1000000}
      - --min-episodes=${HIPPO_REPLAY_MIN_EPISODES:-10}
      # The learner config's replay ratio (docker-compose.yml says how it is set).
      - --samples-per-insert=${HIPPO_REPLAY_SAMPLES_PER_INSERT:-800}
      - --spi-tolerance=${HIPPO_REPLAY_SPI_TOLERANCE:-1600}
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    volumes:
      - replay-data:/data
      - iceoryx2:/tmp/iceoryx2
      - {type: volume, source: shm, target: /dev/shm, volume: {nocopy: true}}
    networks: [backend, frontend]
    ports:
      - {target: 50051, published: "${HIPPO_REPLAY_PORT:-50051}", protocol: tcp, mode: host}
      - {target: 9091, published: "${HIPPO_REPLAY_METRICS_PORT:-9091}", protocol: tcp, mode: host}
    healthcheck:
      test: ["CMD", "/usr/local/bin/hippo-health", "127.0.0.1:50051"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 20s
    deploy:
      <<: *on-manager

  learner:
    <<: *service
    image: ${HIPPO_REGISTRY:-}hippo/learner:${HIPPO_TAG:-local}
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
      OMP_NUM_THREADS: ${HIPPO_TORCH_THREADS:-2}
    volumes:
      - learner-runs:/data
    networks: [backend, frontend]
    ports:
      - {target: 50052, published: "${HIPPO_LEARNER_PORT:-50052}", protocol: tcp, mode: host}
      - {target: 9090, published: "${HIPPO_METRICS_PORT:-9090}", protocol: tcp, mode: host}
    healthcheck:
      test: ["CMD", "/usr/local/bin/hippo-health", "127.0.0.1:50052"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 30s
    deploy:
      <<: *on-manager

  # Same-host actors: episodes over iceoryx2 through replay's shared memory, on replay's node.
  actor:
    <<: *service
    image: ${HIPPO_REGISTRY:-}hippo/actor:${HIPPO_TAG:-local}
    command: ["run"]
    environment:
      RUST_LOG: ${RUST_LOG:-info}
      HIPPO_TASK: ${HIPPO_TASK:-pendulum}
      HIPPO_TRANSPORT: ipc
      HIPPO_REPLAY_URL: http://replay:50051
      HIPPO_LEARNER_URL: http://learner:50052
    volumes:
      - iceoryx2:/tmp/iceoryx2
      - {type: volume, source: shm, target: /dev/shm, volume: {nocopy: true}}
    networks: [backend]
    deploy:
      <<: *on-manager
      replicas: 1
      resources:
        limits:
          cpus: "${HIPPO_ACTOR_CPUS:-0.5}"

  # Actors on any node: episodes over gRPC.
  actor-grpc:
    <<: *service
    image: ${HIPPO_REGISTRY:-}hippo/actor:${HIPPO_TAG:-local}
    command: ["run"]
    environment:
      RUST_LOG: ${RUST_LOG:-info}
      HIPPO_TASK: ${HIPPO_TASK:-pendulum}
      HIPPO_TRANSPORT: grpc
      HIPPO_REPLAY_URL: http://replay:50051
      HIPPO_LEARNER_URL: http://learner:50052
    networks: [backend]
    deploy:
      endpoint_mode: dnsrr
      replicas: 1
      restart_policy:
        condition: any
        delay: 2s
      resources:
        limits:
          cpus: "${HIPPO_ACTOR_CPUS:-0.5}"

networks:
  backend:
    driver: overlay
    internal: true
  frontend:
    driver: overlay

volumes:
  replay-data: {}
  learner-runs: {}
  iceoryx2: {}
  # iceoryx2's shared memory, as in docker-compose.yml (mounted with `nocopy`, as there: a swarm task that
  # copied its image's /dev/shm, root's with mode 0755, onto the empty volume left it unwritable for the
  # unprivileged user, and no process could make an iceoryx2 node).
  shm:
    driver_opts:
      type: tmpfs
      device: tmpfs
      o: "size=${HIPPO_SHM_SIZE:-2g},mode=1777"
