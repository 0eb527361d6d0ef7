#!/usr/bin/env bash
# Actor scaling: total environment steps per second that reach replay with 1, 2 and 4 actor processes
# (iceoryx2, pendulum, the learner's LSTM-64 policy, each stepping --envs instances batched), next to the
# learner's update rate while they run, on this machine. Release binaries, fsync on (the real guarantee),
# each row a fresh replay + learner + N actors for SECONDS, measured after a warm-up.
# Usage: scripts/bench_scaling.sh [seconds=20] [envs=16] [counts="1 2 4"]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
seconds=${1:-20} envs=${2:-16} counts=${3:-"1 2 4"}
scripts/setup.sh
cargo build --release --locked --quiet --workspace --bins
bin=target/release
work=$(mktemp -d /tmp/hippo-scaling.XXXXXX)
export HIPPO_TOKEN=bench RUST_LOG=warn
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; rm -rf "$work"; }
trap cleanup EXIT
status() { "$bin/hippo" status --json --learner "http://127.0.0.1:$lport" --replay "http://127.0.0.1:$rport"; }

echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) logical cores"
echo "pendulum, LSTM-64 policy, $envs instances per actor, iceoryx2 ingest with fsync, ${seconds} s per row"
printf '%-8s %16s %16s %18s %16s\n' actors "env steps/s" "per actor" "episodes/s" "learner upd/s"
for n in $counts; do
  base=$((20000 + ($$ % 2000) * 10 + n)) && rport=$base lport=$((base + 5)) mport=$((base + 8))
  svc="hippo/bench/scaling-$$-$n"
  "$bin/hippo-replay" --listen "127.0.0.1:$rport" --data-dir "$work/replay-$n" --ipc-service "$svc" \
    --min-episodes 32 > "$work/replay-$n.log" 2>&1 & pids+=($!)
  sleep 1
  "$bin/hippo-learner" --config configs/pendulum-rdpg.toml --set run.torch_threads=1 \
    --replay "http://127.0.0.1:$rport" --listen "127.0.0.1:$lport" --metrics-listen "127.0.0.1:$mport" \
    --run-dir "$work/learner-$n" --set run.eval_every_env_steps=0 > "$work/learner-$n.log" 2>&1 & pids+=($!)
  for ((k = 0; k < n; k++)); do
    "$bin/hippo-actor" run --task pendulum --transport ipc --ipc-service "$svc" --envs "$envs" \
      --replay "http://127.0.0.1:$rport" --learner "http://127.0.0.1:$lport" --warmup-episodes 0 \
      > /dev/null 2>&1 & pids+=($!)
  done
  for ((w = 0; w < 60; w++)); do status > /dev/null 2>&1 && break; sleep 0.5; done
  status > /dev/null || { echo "bench_scaling: the service did not come up:" >&2; cat "$work/learner-$n.log" >&2; exit 1; }
  sleep 5  # warm-up: policies published, actors past their first batch
  s0=$(status) t0=$(date +%s.%N)
  sleep "$seconds"
  s1=$(status) t1=$(date +%s.%N)
  dt=$(python3 -c "print($t1 - $t0)")
  steps=$(python3 -c "import json; a=json.loads('''$s0'''); b=json.loads('''$s1'''); print((b['replay']['inserted_steps']-a['replay']['inserted_steps'])/$dt, (b['replay']['inserted_episodes']-a['replay']['inserted_episodes'])/$dt, (b['learner']['updates']-a['learner']['updates'])/$dt)")
  read -r sps eps ups <<< "$steps"
  printf '%-8s %16.0f %16.0f %18.1f %16.1f\n' "$n" "$sps" "$(python3 -c "print($sps / $n)")" "$eps" "$ups"
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; pids=()
done
