# The chaos soak's layer over docker-compose.yml (scripts/chaos_soak.sh writes HIPPO_CHAOS_DIR): replay's
# log, the learner's run folder and the actors' ack logs live in host folders that the soak reads after
# the run, and every actor appends each acknowledgement it receives to a file of its own there.
services:
  replay:
    volumes:
      - ${HIPPO_CHAOS_DIR:?set by scripts/chaos_soak.sh}/replay:/data
  learner:
    volumes:
      - ${HIPPO_CHAOS_DIR:?set by scripts/chaos_soak.sh}/learner:/data
  actor:
    environment:
      HIPPO_ACK_LOG: /acks
    volumes:
      - ${HIPPO_CHAOS_DIR:?set by scripts/chaos_soak.sh}/acks:/acks
  actor-grpc:
    environment:
      HIPPO_ACK_LOG: /acks
    volumes:
      - ${HIPPO_CHAOS_DIR:?set by scripts/chaos_soak.sh}/acks:/acks
