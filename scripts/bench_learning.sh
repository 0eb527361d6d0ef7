#!/usr/bin/env bash
# The pendulum learning benchmark: RDPG and RSVG(0) on 3 seeds each, DDPG on the same angle-only
# observations and DDPG on the full state (the oracle), 50 k environment steps each, from the presets in
# configs/. Runs two trainings at a time with one libtorch thread each (the 2-core machine shared), then
# plots every run's evaluation curve into runs/bench-learning/pendulum.png and prints a table.
# Usage: scripts/bench_learning.sh [out-dir]   (default runs/bench-learning)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out=${1:-runs/bench-learning}
mkdir -p "$out"
scripts/setup.sh
cargo build --release --locked --quiet -p cli --bin hippo
hippo=target/release/hippo
jobs=(
  "rdpg 0" "rdpg 1" "rdpg 2" "rsvg0 0" "rsvg0 1" "rsvg0 2" "ddpg 0" "full-ddpg 0"
)
run() {
  local algo=$1 seed=$2 dir="$out/pendulum-$1-seed$2"
  rm -rf "$dir"
  local start=$(date +%s)
  "$hippo" train --config "configs/pendulum-$algo.toml" --set run.seed="$seed" --set run.torch_threads=1 \
    --run-dir "$dir" --device cpu > "$dir.log" 2>&1
  echo "$(( $(date +%s) - start ))" > "$dir/wall_seconds"
}
for ((i = 0; i < ${#jobs[@]}; i += 2)); do
  run ${jobs[i]} &
  if (( i + 1 < ${#jobs[@]} )); then run ${jobs[i+1]} & fi
  wait
done
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores; two runs at a time"
printf '%-22s %12s %12s %10s %12s\n' run "final mean" "final std" "wall (s)" "first >= -200"
for d in "$out"/pendulum-*/; do
  name=$(basename "$d")
  last=$(tail -n 1 "$d/eval.csv")
  first=$(awk -F, 'NR > 1 && $5 >= -200 { print $1; exit }' "$d/eval.csv")
  printf '%-22s %12.1f %12.1f %10s %12s\n' "$name" "$(echo "$last" | cut -d, -f5)" "$(echo "$last" | cut -d, -f6)" \
    "$(cat "$d/wall_seconds")" "${first:--}"
done
args=()
for d in "$out"/pendulum-*/; do
  algo=$(basename "$d" | sed -e 's/^pendulum-//' -e 's/-seed[0-9]*$//')
  case $algo in full-ddpg) label="DDPG, full state (oracle)" ;; *) label=$(echo "$algo" | tr a-z A-Z) ;; esac
  args+=("$label=$d")
done
"$hippo" plot "${args[@]}" --out "$out/pendulum.png" --title "pendulum (angle only): evaluation return, 100 episodes"
