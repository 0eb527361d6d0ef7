#!/usr/bin/env bash
# Builds the hippo Python package (python/, maturin + pyo3) and installs it into the project's own Python
# environment, .deps/python (a venv, git-ignored), with the exact pins of python/requirements.txt.
# Idempotent: the pins are installed once (a stamp records them), and the wheel is rebuilt and reinstalled
# only when a source it is built from is newer than the installed copy.
# Prints the environment's python on stdout, so that callers can run `$(scripts/python_env.sh) -m ...`.
# Usage: scripts/python_env.sh [--force]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
venv=.deps/python
py="$root/$venv/bin/python"
say() { echo "[python] $*" >&2; }
# maturin runs patchelf, which the pins install into the environment's bin/.
export PATH="$root/$venv/bin:$PATH"

if [[ ! -x $py ]]; then
  say "creating $venv"
  "${PYTHON:-python3}" -m venv "$venv"
fi
if ! cmp -s python/requirements.txt "$venv/requirements.stamp"; then
  say "installing python/requirements.txt into $venv"
  "$py" -m pip install --quiet --disable-pip-version-check -r python/requirements.txt
  cp python/requirements.txt "$venv/requirements.stamp"
fi

# Rebuild when any file the wheel is made of is newer than the installed package's stamp.
stamp="$venv/hippo.stamp"
newer=$(find python/src python/hippo python/Cargo.toml python/pyproject.toml tasks/src policy/src contract/src \
  actor/src net/src proto Cargo.lock -newer "$stamp" -print -quit 2>/dev/null || echo rebuild)
if [[ ${1:-} == --force || ! -f $stamp || -n $newer ]]; then
  say "building the hippo wheel (maturin, release) and installing it into $venv"
  # maturin's patchelf edits the linked module in place, through the hard link cargo keeps to it; remove
  # both so that cargo links the module afresh, or the next repair finds its own renamed libmujoco.
  rm -rf target/wheels target/maturin/lib_hippo.so target/release/deps/lib_hippo.so
  "$venv/bin/maturin" build --quiet --release --locked -m python/Cargo.toml --interpreter "$py" >&2
  "$py" -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps target/wheels/hippo-*.whl
  touch "$stamp"
fi
echo "$py"
