#!/usr/bin/env bash
# The learner update side by side with the same update in PyTorch (scripts/bench_learner_torch.py), in one
# run on one machine: ROUNDS rounds, each timing four schedules in turn (PyTorch one half after the other,
# PyTorch with the critic's and the actor's halves on two Python threads, hippo the same two ways), then
# the medians, the best hippo against the best PyTorch, and the achieved GFLOP/s beside the machine's
# SGEMM peak (libtorch's own matmul, the same threads). Shared machines are noisy: alternating the
# schedules in rounds keeps the comparison fair.
#
#   scripts/bench_learner.sh [ROUNDS=3] [THREADS=2] [UPDATES=40] [BATCH=16]
#
# BATCH (episodes of 200 steps per update) other than 16 measures the batch lever: the lines then also give
# the samples (episode steps) per second.
# PyTorch is the project's Python environment's (scripts/python_env.sh: torch==2.11.0, the libtorch that tch
# links).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
rounds=${1:-3}
threads=${2:-2}
updates=${3:-40}
batch=${4:-16}

scripts/setup.sh
python=$(scripts/python_env.sh)
cargo build --release --locked --quiet -p cli --bin hippo

rate() { grep '^updates/s' | awk '{print $2}'; }
# hippo's processes keep libtorch's freed CPU memory for the next update (learner/src/alloc.rs sets glibc's
# thresholds); PyTorch gets the same settings through glibc's environment variables.
torch_env=(env MALLOC_MMAP_THRESHOLD_=268435456 MALLOC_TRIM_THRESHOLD_=1073741824 MALLOC_TOP_PAD_=67108864)
py=() pyo=() serial=() split=()
for r in $(seq "$rounds"); do
  py+=("$("${torch_env[@]}" "$python" scripts/bench_learner_torch.py --threads "$threads" --updates "$updates" --batch "$batch" | rate)")
  pyo+=("$("${torch_env[@]}" "$python" scripts/bench_learner_torch.py --threads "$threads" --updates "$updates" --batch "$batch" --overlap | rate)")
  out=$(target/release/hippo bench-learner --threads "$threads" --updates "$updates" --batch "$batch")
  rates=$(rate <<<"$out")
  serial+=("$(sed -n 1p <<<"$rates")")
  split+=("$(sed -n 2p <<<"$rates")")
  echo "round $r updates/s: PyTorch ${py[-1]} (one half after the other), ${pyo[-1]} (halves on two threads);" \
    "hippo ${serial[-1]}, ${split[-1]:-n/a}"
done
grep -m1 '^machine' <<<"$out"
peak=$("$python" - "$threads" <<'PY'
import sys, time, torch
torch.set_num_threads(int(sys.argv[1]))
n = 2048
a, b = torch.rand(n, n), torch.rand(n, n)
for _ in range(3):
    a @ b
reps, start = 10, time.perf_counter()
for _ in range(reps):
    a @ b
print(f"{2 * n**3 * reps / (time.perf_counter() - start) / 1e9:.1f}")
PY
)
python3 - "${py[*]}" "${pyo[*]}" "${serial[*]}" "${split[*]}" "$peak" "$threads" "$batch" <<'PY'
import statistics, sys
py, pyo, serial, split = ([float(x) for x in arg.split()] for arg in sys.argv[1:5])
peak, threads, batch = float(sys.argv[5]), sys.argv[6], int(sys.argv[7])
m = statistics.median
print(f"median updates/s over {len(py)} rounds:")
print(f"  PyTorch {m(py):.1f} one half after the other, {m(pyo):.1f} halves on two threads")
print(f"  hippo   {m(serial):.1f} one half after the other" + (f", {m(split):.1f} halves side by side" if split else ""))
best_py = max(m(py), m(pyo))
best_hippo = max([m(serial)] + ([m(split)] if split else []))
print(f"best hippo / best PyTorch: {best_hippo / best_py:.2f}x")
if batch != 16:
    steps = batch * 200
    print(f"batch {batch} x 200: samples/s hippo {best_hippo * steps:.0f}, PyTorch {best_py * steps:.0f}")
# FLOP per update, by a count of the networks' multiply-adds (2 FLOP each; a backward pass as 2 forward
# passes, the frozen head's as 1: only its input gradient is taken). Batch x 200, LSTM-64, heads 128x128.
rows, rows1 = batch * 200, batch * 201
trunk = 2 * (2 * 32 + 1 * 8 + 40 * 256 + 64 * 256)
actor_head = 2 * (64 * 128 + 128 * 128 + 128 * 1)
critic_head = 2 * (65 * 128 + 128 * 128 + 128 * 1)
actor, critic = trunk + actor_head, trunk + critic_head
flop = rows1 * (actor + critic) + rows * (3 * critic + 3 * actor + 2 * critic_head)
gf = flop / 1e9
print(f"about {gf:.2f} GFLOP per update: hippo {gf * best_hippo:.0f} GFLOP/s, PyTorch {gf * best_py:.0f} GFLOP/s,"
      f" SGEMM peak {peak:.0f} GFLOP/s (2048x2048 fp32 matmul, {threads} threads)")
PY
