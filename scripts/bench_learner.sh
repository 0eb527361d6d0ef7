#!/usr/bin/env bash
# The learner update side by side with the same update in PyTorch (scripts/bench_learner_torch.py), in one
# run on one machine: ROUNDS rounds, each timing PyTorch, then hippo (one half after the other, then the
# critic's and the actor's halves side by side), and the medians with their ratios at the end. Shared
# machines are noisy; alternating the two in rounds keeps the comparison fair.
#
#   scripts/bench_learner.sh [ROUNDS=3] [THREADS=2] [UPDATES=40]
#
# PyTorch comes from PyPI (torch==2.11.0, the libtorch that tch links, with its CUDA wheels: a few GB, once)
# into a virtual environment under target/bench-venv.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
rounds=${1:-3}
threads=${2:-2}
updates=${3:-40}

venv=target/bench-venv
if ! "$venv/bin/python" -c "import torch" 2>/dev/null; then
  echo "[bench_learner] installing torch==2.11.0 into $venv (once; a few GB from PyPI)" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet torch==2.11.0 numpy
fi
scripts/setup.sh
cargo build --release --locked --quiet -p cli --bin hippo

py=() serial=() split=()
for r in $(seq "$rounds"); do
  out=$("$venv/bin/python" scripts/bench_learner_torch.py --threads "$threads" --updates "$updates")
  py+=("$(grep -m1 '^updates/s' <<<"$out" | awk '{print $2}')")
  out=$(target/release/hippo bench-learner --threads "$threads" --updates "$updates")
  rates=$(grep '^updates/s' <<<"$out" | awk '{print $2}')
  serial+=("$(sed -n 1p <<<"$rates")")
  split+=("$(sed -n 2p <<<"$rates")")
  echo "round $r: PyTorch ${py[-1]}, hippo one after the other ${serial[-1]}, hippo halves side by side ${split[-1]:-n/a} updates/s"
done
grep -m1 '^machine' <<<"$out"
python3 - "${py[*]}" "${serial[*]}" "${split[*]}" <<'PY'
import statistics, sys
py, serial, split = ([float(x) for x in arg.split()] for arg in sys.argv[1:4])
m = statistics.median
print(f"median updates/s over {len(py)} rounds: PyTorch {m(py):.1f}, hippo {m(serial):.1f} (one half after the other)"
      + (f", {m(split):.1f} (halves side by side)" if split else ""))
print(f"hippo / PyTorch: {m(serial) / m(py):.2f}x one after the other"
      + (f", {m(split) / m(py):.2f}x side by side" if split else ""))
PY
