# One Dockerfile for every role: deploy/build-images.sh stages each role's files (binaries or the Python
# actor's interpreter and packages, the shared libraries they load, folders) into a build context of its
# own, copies this file there and appends the role's ENTRYPOINT.
ARG BASE=scratch
FROM ${BASE}
COPY rootfs/ /
# Data folders (/data, /tmp/iceoryx2) belong to the unprivileged user the services run as, so named
# volumes mounted there start writable.
COPY --chown=10001:10001 data/ /
ENV LD_LIBRARY_PATH=/usr/local/lib/hippo \
    PATH=/usr/local/bin:/usr/bin:/bin
WORKDIR /opt/hippo
USER 10001:10001
