#!/usr/bin/env bash
# Time to solve, per task: each task's own training command, one after the other and alone on the
# machine, each stopped (SIGTERM: it evaluates and checkpoints first) once `hippo time` finds the task's
# bar met at HOLD evaluations in a row, or left to finish when it never is. Writes, per task, the report
# of `hippo time` (every evaluation with its wall-clock, updates/s and where the time went, then the
# first evaluation at the bar, and the first from which it held) and its CSV into OUT, with the machine's
# CPU at the top of the report and, at the bottom, how the machine's CPU time went while the run lasted
# (/proc/stat: busy, idle, and stolen by the hypervisor on a virtual machine, which slows every figure).
# Evaluations swing: one reading at the bar is not yet a solved task.
#
#   HOLD=3 scripts/time_to_solve.sh [OUT=results/speed/time-to-solve] [TASK...]
#
# TASK is one of pendulum, pixel-reacher, watermaze, pixel-pendulum, cartpole (default: all five, in that
# order). The runs go to runs/time-to-solve/TASK; an existing run folder there is removed first.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out=${1:-results/speed/time-to-solve}
shift || true
tasks=("$@")
[[ ${#tasks[@]} -gt 0 ]] || tasks=(pendulum pixel-reacher watermaze pixel-pendulum cartpole)
hold=${HOLD:-3}

# The command a user types for each task (the README's, or the preset's as docs/results.md gives it) and
# the bar its results are held to, read on the evaluations during training.
declare -A config=(
  [pendulum]=""
  [watermaze]="--config configs/watermaze-rdpg.toml"
  [pixel-reacher]="--config configs/pixel-reacher-rdpg.toml"
  [pixel-pendulum]="--config configs/pixel-pendulum-rdpg.toml"
  [cartpole]="--config configs/cartpole-rdpg.toml"
)
declare -A bar=(
  [pendulum]="--min-return -200"
  [watermaze]="--max-paired2 0.6"
  [pixel-reacher]="--min-success 0.9"
  [pixel-pendulum]="--min-return -250"
  [cartpole]="--min-success 0.8"
)
for t in "${tasks[@]}"; do
  [[ -n ${bar[$t]+x} ]] || { echo "time_to_solve: unknown task '$t' (known: ${!bar[*]})" >&2; exit 2; }
done

./hippo train --help >/dev/null # installs and builds once, before any clock starts
hippo=target/release/hippo
mkdir -p "$out" runs/time-to-solve
cpu=$(grep -m1 '^model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')
# The machine's CPU time since boot, in ticks: busy (user, nice, system, irq, softirq), idle (with iowait),
# steal.
cpu_ticks() { awk '/^cpu /{print $2+$3+$4+$7+$8, $5+$6, $9}' /proc/stat; }
for t in "${tasks[@]}"; do
  run=runs/time-to-solve/$t
  rm -rf "$run"
  read -r busy0 idle0 steal0 < <(cpu_ticks)
  started=$(date -u +%FT%TZ)
  # shellcheck disable=SC2086 # the config and bar are word lists
  ./hippo train ${config[$t]} --run-dir "$run" >"$run.log" 2>&1 &
  pid=$!
  echo "[time_to_solve] $t: ./hippo train ${config[$t]} --run-dir $run (pid $pid), bar: ${bar[$t]}" >&2
  while kill -0 "$pid" 2>/dev/null; do
    sleep 15
    # shellcheck disable=SC2086
    if "$hippo" time "$run" ${bar[$t]} --hold "$hold" 2>/dev/null | grep -q 'first met'; then
      echo "[time_to_solve] $t: bar met; stopping the run" >&2
      kill -TERM "$pid" 2>/dev/null || true
      break
    fi
  done
  wait "$pid" || true
  read -r busy1 idle1 steal1 < <(cpu_ticks)
  {
    echo "machine: $cpu, $(nproc) cores"
    echo "command: ./hippo train ${config[$t]} --run-dir $run (started $started)"
    # shellcheck disable=SC2086
    "$hippo" time "$run" ${bar[$t]} --csv "$out/$t.csv"
    # shellcheck disable=SC2086
    "$hippo" time "$run" ${bar[$t]} --hold "$hold" | tail -n 1
    awk -v b=$((busy1 - busy0)) -v i=$((idle1 - idle0)) -v s=$((steal1 - steal0)) 'BEGIN {
      t = b + i + s; printf "machine during the run: busy %.1f %%, idle %.1f %%, stolen by the host %.1f %%\n", 100*b/t, 100*i/t, 100*s/t }'
  } >"$out/$t.txt"
  tail -n 4 "$out/$t.txt" >&2
done
