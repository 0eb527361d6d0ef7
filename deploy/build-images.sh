#!/usr/bin/env bash
# Builds hippo's images — hippo/replay, hippo/learner, hippo/actor, hippo/python-actor — from binaries and
# the Python package built on this machine.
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
# The actor and replay images carry no libtorch; the learner image carries libtorch's CPU libraries; the
# python-actor image carries the project's Python, the hippo package, numpy and gymnasium (no PyTorch).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

profile=release base=scratch tag=local
while [[ $# -gt 0 ]]; do
  case "$1" in
    --profile) profile=${2:?--profile needs a value}; shift 2 ;;
    --base) base=${2:?--base needs a value}; shift 2 ;;
    --tag) tag=${2:?--tag needs a value}; shift 2 ;;
    -h|--help) sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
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

# copy_libs FILE ROOT SYS [SKIP]: the shared libraries FILE loads, glibc and the loader into SYS, the others
# into ROOT/usr/local/lib/hippo, but for those under SKIP (a Python package's own, found beside it).
copy_libs() {
  local file=$1 root=$2 sys=$3 skip=${4:-/nonexistent/} lib
  # ldd prints "name => /path (addr)" per library and "/lib64/ld-linux-x86-64.so.2 (addr)" for the loader.
  while read -r lib; do
    case "$lib" in "$skip"*) continue ;; esac
    case "$(basename "$lib")" in
      ld-linux*|libc.so*|libm.so*|libdl.so*|libpthread.so*|librt.so*|libutil.so*)
        mkdir -p "$sys$(dirname "$lib")"; cp -L "$lib" "$sys$lib" ;;
      *) cp -L "$lib" "$root/usr/local/lib/hippo/" ;;
    esac
  done < <(ldd "$file" | awk '/=> \// {print $3} /^\t\// {print $1}')
  if ldd "$file" | grep -q "not found"; then
    echo "build-images: $file has unresolved libraries:" >&2; ldd "$file" | grep "not found" >&2; exit 1
  fi
}

# layout ROLE: ROLE/rootfs with its folders and a user database of one user, ROLE/sysroot for glibc.
layout() {
  local role=$1 root="$stage/$1/rootfs"
  mkdir -p "$root/usr/local/bin" "$root/usr/local/lib/hippo" "$root/tmp" "$stage/$role/sysroot" \
    "$stage/$role/data/data" "$stage/$role/data/tmp/iceoryx2"
  chmod 1777 "$root/tmp"
  mkdir -p "$root/etc"
  echo "hippo:x:10001:10001:hippo:/data:/sbin/nologin" > "$root/etc/passwd.hippo"
  echo "hippo:x:10001:" > "$root/etc/group.hippo"
}

# finish ROLE ENTRYPOINT: glibc from the sysroot (FROM scratch), the Dockerfile and its ENTRYPOINT line.
finish() {
  local role=$1 entrypoint=$2 root="$stage/$1/rootfs" sys="$stage/$1/sysroot"
  # FROM scratch: glibc, the loader and a user database of one user. Another base keeps its own.
  if [[ "$base" == scratch ]]; then
    cp -a "$sys/." "$root/"
    mv "$root/etc/passwd.hippo" "$root/etc/passwd"; mv "$root/etc/group.hippo" "$root/etc/group"
  else
    rm "$root/etc/passwd.hippo" "$root/etc/group.hippo"
  fi
  cp deploy/Dockerfile "$stage/$role/Dockerfile"
  printf '%s\n' "$entrypoint" >> "$stage/$role/Dockerfile"
}

# stage ROLE BINARY... : ROLE/rootfs (binaries, project libraries, folders) and ROLE/sysroot (glibc + loader)
stage() {
  local role=$1; shift
  local root="$stage/$role/rootfs" sys="$stage/$role/sysroot"
  layout "$role"
  local bin
  for bin in "$@"; do
    objcopy --strip-debug "$bin_dir/$bin" "$root/usr/local/bin/$bin"
    copy_libs "$bin_dir/$bin" "$root" "$sys"
  done
  finish "$role" "ENTRYPOINT [\"/usr/local/bin/hippo-$role\"]"
}

# stage_python: the Python actor (python -m hippo.actor, any Gymnasium environment): the project's Python
# interpreter and its standard library (no tests, IDLE, Tk or pip), the hippo package and the distributions
# it needs (numpy, gymnasium and theirs, read from their metadata), their shared libraries, hippo-health.
stage_python() {
  local role=python-actor root="$stage/python-actor/rootfs" sys="$stage/python-actor/sysroot"
  layout "$role"
  local py prefix ver site
  py=$(scripts/python_env.sh)
  read -r prefix ver site < <("$py" -c 'import sys, sysconfig; print(sys.base_prefix, "%d.%d" % sys.version_info[:2], sysconfig.get_paths()["purelib"])')
  local home="$root/usr/local/python"
  mkdir -p "$home/bin" "$home/lib/python$ver/site-packages"
  cp -L "$prefix/bin/python$ver" "$home/bin/python3"
  tar -C "$prefix/lib/python$ver" --exclude=./test --exclude=./idlelib --exclude=./tkinter --exclude=./turtledemo \
    --exclude=./ensurepip --exclude=./site-packages --exclude='./config-*' --exclude='./lib-dynload/_tkinter*' --exclude=__pycache__ \
    -cf - . \
    | tar -C "$home/lib/python$ver" -xf -
  "$py" - "$site" "$home/lib/python$ver/site-packages" <<'PY'
import importlib.metadata as md, re, shutil, sys
from pathlib import Path
site, dest = Path(sys.argv[1]), Path(sys.argv[2])
todo, seen = ["hippo"], set()
while todo:
    name = re.sub(r"[-_.]+", "-", todo.pop()).lower()
    if name in seen:
        continue
    seen.add(name)
    dist = md.distribution(name)
    for req in dist.requires or []:
        if "extra ==" not in req:  # the package's own needs, not its extras'
            todo.append(re.match(r"[A-Za-z0-9_.-]+", req).group(0))
    for f in dist.files or []:
        src = site / f
        if src.is_file() and "__pycache__" not in f.parts and not str(f).startswith(".."):
            (dest / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / f)
print("build-images: python-actor carries", ", ".join(sorted(seen)), file=sys.stderr)
PY
  copy_libs "$home/bin/python3" "$root" "$sys"
  local so
  while IFS= read -r so; do copy_libs "$so" "$root" "$sys" "$home/"; done \
    < <(find "$home/lib/python$ver/lib-dynload" "$home/lib/python$ver/site-packages" -name '*.so*' -type f)
  objcopy --strip-debug "$bin_dir/hippo-health" "$root/usr/local/bin/hippo-health"
  copy_libs "$bin_dir/hippo-health" "$root" "$sys"
  finish "$role" 'ENV PYTHONHOME=/usr/local/python PYTHONDONTWRITEBYTECODE=1 OPENBLAS_NUM_THREADS=1
ENTRYPOINT ["/usr/local/python/bin/python3", "-m", "hippo.actor"]'
}

stage replay hippo-replay hippo-health
stage actor hippo-actor hippo-health
stage learner hippo-learner hippo hippo-health
mkdir -p "$stage/learner/rootfs/opt/hippo" && cp -r configs "$stage/learner/rootfs/opt/hippo/"
stage_python

for role in replay actor learner python-actor; do
  echo "build-images: hippo/$role:$tag ($(du -sh "$stage/$role/rootfs" | cut -f1) of files, base $base)"
  if ! log=$(docker build --quiet --build-arg "BASE=$base" -t "hippo/$role:$tag" "$stage/$role" 2>&1); then
    echo "$log" >&2; echo "build-images: building hippo/$role:$tag failed" >&2; exit 1
  fi
done
docker images --format '{{.Repository}}:{{.Tag}}  {{.Size}}' | grep -E "^hippo/(replay|actor|learner|python-actor):$tag " || true
