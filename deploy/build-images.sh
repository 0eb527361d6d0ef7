#!/usr/bin/env bash
# Builds hippo's images — hippo/replay, hippo/learner, hippo/actor — from binaries built on this machine.
# No registry is needed: by default every image starts FROM scratch and carries exactly its binaries, the
# shared libraries `ldd` says they load (glibc and the dynamic loader included), and its data folders.
#
#   deploy/build-images.sh [--profile release|debug] [--base IMAGE] [--tag TAG]
#
#   --profile  cargo profile of the binaries (default release; the compose test uses debug, which the
#              test command has already built)
#   --base     base image (default scratch). With a registry, e.g. --base debian:bookworm-slim gives images
#              with a shell; the base's glibc must be at least this machine's (then glibc is not copied).
#   --tag      image tag (default local; compose reads HIPPO_TAG)
#
# The actor and replay images carry no libtorch; the learner image carries libtorch's CPU libraries.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

profile=release base=scratch tag=local
while [[ $# -gt 0 ]]; do
  case "$1" in
    --profile) profile=${2:?--profile needs a value}; shift 2 ;;
    --base) base=${2:?--base needs a value}; shift 2 ;;
    --tag) tag=${2:?--tag needs a value}; shift 2 ;;
    -h|--help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "build-images: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
case "$profile" in
  release) cargo_flags=(--release) ; bin_dir=target/release ;;
  debug) cargo_flags=() ; bin_dir=target/debug ;;
  *) echo "build-images: --profile must be release or debug, got '$profile'" >&2; exit 2 ;;
esac
command -v docker >/dev/null || { echo "build-images: docker not found; install Docker Engine to build the images" >&2; exit 1; }
docker info >/dev/null 2>&1 || { echo "build-images: the Docker daemon is not reachable (is it running, may this user use it?)" >&2; exit 1; }

scripts/setup.sh
# The same feature resolution as `cargo test --workspace`, so a debug build reuses the test build.
cargo build "${cargo_flags[@]}" --locked --workspace --bins
stage=target/deploy
rm -rf "$stage"

# stage ROLE BINARY... : ROLE/rootfs (binaries, project libraries, folders) and ROLE/sysroot (glibc + loader)
stage() {
  local role=$1; shift
  local root="$stage/$role/rootfs" sys="$stage/$role/sysroot"
  mkdir -p "$root/usr/local/bin" "$root/usr/local/lib/hippo" "$root/tmp" "$sys" "$stage/$role/data/data" \
    "$stage/$role/data/tmp/iceoryx2"
  chmod 1777 "$root/tmp"
  mkdir -p "$root/etc"
  echo "hippo:x:10001:10001:hippo:/data:/sbin/nologin" > "$root/etc/passwd.hippo"
  echo "hippo:x:10001:" > "$root/etc/group.hippo"
  local bin lib
  for bin in "$@"; do
    objcopy --strip-debug "$bin_dir/$bin" "$root/usr/local/bin/$bin"
    # ldd prints "name => /path (addr)" per library and "/lib64/ld-linux-x86-64.so.2 (addr)" for the loader.
    while read -r lib; do
      case "$(basename "$lib")" in
        ld-linux*|libc.so*|libm.so*|libdl.so*|libpthread.so*|librt.so*)
          mkdir -p "$sys$(dirname "$lib")"; cp -L "$lib" "$sys$lib" ;;
        *) cp -L "$lib" "$root/usr/local/lib/hippo/" ;;
      esac
    done < <(ldd "$bin_dir/$bin" | awk '/=> \// {print $3} /^\t\// {print $1}')
    if ldd "$bin_dir/$bin" | grep -q "not found"; then
      echo "build-images: $bin has unresolved libraries:" >&2; ldd "$bin_dir/$bin" | grep "not found" >&2; exit 1
    fi
  done
  # FROM scratch: glibc, the loader and a user database of one user. Another base keeps its own.
  if [[ "$base" == scratch ]]; then
    cp -a "$sys/." "$root/"
    mv "$root/etc/passwd.hippo" "$root/etc/passwd"; mv "$root/etc/group.hippo" "$root/etc/group"
  else
    rm "$root/etc/passwd.hippo" "$root/etc/group.hippo"
  fi
  cp deploy/Dockerfile "$stage/$role/Dockerfile"
  printf 'ENTRYPOINT ["/usr/local/bin/hippo-%s"]\n' "$role" >> "$stage/$role/Dockerfile"
}

stage replay hippo-replay hippo-health
stage actor hippo-actor hippo-health
stage learner hippo-learner hippo hippo-health
mkdir -p "$stage/learner/rootfs/opt/hippo" && cp -r configs "$stage/learner/rootfs/opt/hippo/"

for role in replay actor learner; do
  echo "build-images: hippo/$role:$tag ($(du -sh "$stage/$role/rootfs" | cut -f1) of files, base $base)"
  if ! log=$(docker build --quiet --build-arg "BASE=$base" -t "hippo/$role:$tag" "$stage/$role" 2>&1); then
    echo "$log" >&2; echo "build-images: building hippo/$role:$tag failed" >&2; exit 1
  fi
done
docker images --format '{{.Repository}}:{{.Tag}}  {{.Size}}' | grep -E "^hippo/(replay|actor|learner):$tag " || true
