#!/usr/bin/env bash
# Installs what hippo needs to build and run into .deps/ (git-ignored), idempotently:
#   - libtorch 2.11.0 (for tch 0.24) from the PyPI torch==2.11.0 wheel, plus the two CUDA runtime
#     wheels libtorch_cpu needs to load even on CPU (libcudart.so.13, libcupti.so.13);
#   - MuJoCo 3.17.0 (for mujoco-rs 7.0.0) from the PyPI mujoco==3.17.0 wheel.
# Only include/ and lib/ are unpacked from the wheels. A stamp file records what was installed, so a second
# run downloads nothing. Cargo finds everything through .cargo/config.toml; binaries carry an rpath.
# Usage: scripts/setup.sh            (quiet when everything is present)
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
deps="$root/.deps"
python=${PYTHON:-python3}

TORCH_SPEC='torch==2.11.0'
CUDA_SPECS=('nvidia-cuda-runtime==13.0.96.*' 'nvidia-cuda-cupti==13.0.85.*')
MUJOCO_SPEC='mujoco==3.17.0'
MUJOCO_SO='libmujoco.so.3.17.0'
stamp_text="$TORCH_SPEC ${CUDA_SPECS[*]} $MUJOCO_SPEC layout-2"

say() { echo "[setup] $*" >&2; }

if [[ -f "$deps/stamp" && "$(cat "$deps/stamp")" == "$stamp_text" \
      && -f "$deps/torch/lib/libtorch_cpu.so" && -f "$deps/mujoco/lib/libmujoco.so" \
      && -f "$deps/nvidia/cu13/lib/libcudart.so.13" ]]; then
  exit 0
fi

command -v "$python" >/dev/null || { say "error: $python not found; install Python 3 with pip"; exit 1; }
"$python" -m pip --version >/dev/null 2>&1 || { say "error: pip is missing for $python"; exit 1; }
command -v cc >/dev/null || { say "error: a C/C++ compiler (gcc, g++) is needed"; exit 1; }

mkdir -p "$deps/wheels"
say "downloading wheels into $deps/wheels (pip reuses its cache on a second machine-wide run)"
"$python" -m pip download --quiet --no-deps --only-binary=:all: -d "$deps/wheels" \
  "$TORCH_SPEC" "${CUDA_SPECS[@]}" "$MUJOCO_SPEC"

say "unpacking include/ and lib/ from the wheels"
rm -rf "$deps/torch" "$deps/nvidia" "$deps/cuda" "$deps/mujoco"
"$python" - "$deps" "$MUJOCO_SO" <<'PY'
import glob, os, sys, zipfile
deps, mujoco_so = sys.argv[1], sys.argv[2]

def unpack(pattern, prefixes, dest_of):
    wheels = sorted(glob.glob(os.path.join(deps, "wheels", pattern)))
    if not wheels:
        sys.exit(f"[setup] error: no wheel matching {pattern} in {deps}/wheels")
    with zipfile.ZipFile(wheels[-1]) as z:
        for info in z.infolist():
            name = info.filename
            if info.is_dir() or not any(name.startswith(p) for p in prefixes):
                continue
            out = dest_of(name)
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with z.open(info) as src, open(out, "wb") as dst:
                while chunk := src.read(1 << 20):
                    dst.write(chunk)
            mode = (info.external_attr >> 16) & 0o777
            os.chmod(out, mode or 0o644)

unpack("torch-2.11.0-*.whl", ("torch/lib/", "torch/include/"),
       lambda n: os.path.join(deps, n))
for pattern in ("nvidia_cuda_runtime-*.whl", "nvidia_cuda_cupti-*.whl"):
    # Keep the wheels' layout: libtorch_cpu's RPATH looks in $ORIGIN/../../nvidia/cu13/lib.
    unpack(pattern, ("nvidia/cu13/lib/",), lambda n: os.path.join(deps, n))
unpack("mujoco-3.17.0-*.whl", ("mujoco/" + mujoco_so, "mujoco/include/"),
       lambda n: os.path.join(deps, "mujoco", "lib" if n.endswith(mujoco_so) else "", n[len("mujoco/"):]))
PY
ln -sf "$MUJOCO_SO" "$deps/mujoco/lib/libmujoco.so"
[[ -f "$deps/torch/lib/libtorch_cpu.so" ]] || { say "error: libtorch_cpu.so missing after unpacking"; exit 1; }
[[ -f "$deps/nvidia/cu13/lib/libcudart.so.13" ]] || { say "error: libcudart.so.13 missing after unpacking"; exit 1; }
rm -rf "$deps/wheels"  # pip keeps its own cache; the unpacked files are what we need
echo "$stamp_text" > "$deps/stamp"
say "done: libtorch in .deps/torch, MuJoCo in .deps/mujoco/lib, CUDA runtime in .deps/nvidia/cu13/lib"
