#!/usr/bin/env bash
# How fast the compose stack, as it stands, learns the pendulum next to `hippo train` on this machine:
# the wall-clock seconds from the start to the first evaluation at or above the bar, with the environment
# steps and updates it took. Both run with their defaults (configs/pendulum-rdpg.toml), one after the
# other on the same machine; the stack with four actors (one iceoryx2 actor scaled to three, and the gRPC
# actor), as a new user would start it.
#
#   scripts/bench_stack.sh [--bar R] [--timeout S] [--tag TAG] [--out DIR]
#
#   --bar      evaluation return to reach (default -200)
#   --timeout  seconds each may take (default 900)
#   --tag      image tag (default local: build the images first with ./hippo images)
#   --out      folder for the logs and stack.csv / train.csv (the evaluations, with seconds since the start);
#              default runs/bench-stack; it must not exist yet
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bar=-200 timeout=900 tag=local out=runs/bench-stack
while [[ $# -gt 0 ]]; do
  case "$1" in
    --bar) bar=${2:?}; shift 2 ;;
    --timeout) timeout=${2:?}; shift 2 ;;
    --tag) tag=${2:?}; shift 2 ;;
    --out) out=${2:?}; shift 2 ;;
    -h|--help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "bench_stack: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
[[ ! -e $out ]] || { echo "bench_stack: $out exists; remove it or give another --out" >&2; exit 2; }
for role in replay learner actor; do
  docker image inspect "hippo/$role:$tag" >/dev/null 2>&1 \
    || { echo "bench_stack: image hippo/$role:$tag missing; build it with ./hippo images --tag $tag" >&2; exit 2; }
done
scripts/setup.sh
cargo build --release --locked --quiet -p cli --bin hippo
hippo=$PWD/target/release/hippo
mkdir -p "$out"
out=$(cd "$out" && pwd)

free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
RP=$(free_port) LP=$(free_port) MP=$(free_port)
project=hippo-bench-$$
cat >"$out/compose.env" <<EOF
HIPPO_TOKEN=$(head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n')
HIPPO_TAG=$tag
HIPPO_ENV_FILE=$out/compose.env
HIPPO_REPLAY_PORT=$RP
HIPPO_LEARNER_PORT=$LP
HIPPO_METRICS_PORT=$MP
EOF
compose() { docker-compose -p "$project" -f deploy/docker-compose.yml --env-file "$out/compose.env" "$@"; }
trap 'compose down -v -t 5 >/dev/null 2>&1 || true' EXIT

echo "stack: docker-compose up -d, then --scale actor=3"
t0=$(date +%s.%N)
compose up -d >"$out/stack-up.log" 2>&1
compose up -d --no-recreate --scale actor=3 >>"$out/stack-up.log" 2>&1
echo "seconds,updates,env_steps,return_mean" >"$out/stack.csv"
stack_s="" seen=0 last='{}'
while true; do
  t=$(python3 -c "print(f'{$(date +%s.%N) - $t0:.1f}')")
  if s=$(timeout 10 "$hippo" status --learner "http://127.0.0.1:$LP" --replay "" --json 2>/dev/null); then
    last=$s
    n=$(jq '.learner.evaluations' <<<"$s")
    if ((n > seen)); then
      seen=$n
      row=$(jq -r '.learner.last_eval | [.updates, .env_steps, .return_mean] | @csv' <<<"$s")
      echo "$t,$row" >>"$out/stack.csv"
      ret=${row##*,}
      echo "  $t s: evaluation ${row}"
      if python3 -c "import sys; sys.exit(0 if $ret >= $bar else 1)"; then stack_s=$t stack_row=$row; break; fi
    fi
  fi
  python3 -c "import sys; sys.exit(0 if $t < $timeout else 1)" || break
  sleep 2
done
ups=$(jq '.learner.updates_per_second // empty' <<<"$last")
compose logs --no-color >"$out/stack.log" 2>&1 || true
compose down -v -t 5 >/dev/null 2>&1

echo "hippo train: the default run"
t0=$(date +%s.%N)
echo "seconds,updates,env_steps,return_mean" >"$out/train.csv"
train_s=""
"$hippo" train --run-dir "$out/train-run" > "$out/train.log" 2>&1 &
train=$!
while kill -0 "$train" 2>/dev/null; do
  t=$(python3 -c "print(f'{$(date +%s.%N) - $t0:.1f}')")
  if [[ -f $out/train-run/eval.csv ]]; then
    rows=$(($(wc -l <"$out/train-run/eval.csv") - 1))
    have=$(($(wc -l <"$out/train.csv") - 1))
    if ((rows > have)); then
      row=$(tail -n 1 "$out/train-run/eval.csv" | cut -d, -f1,2,5)
      IFS=, read -r steps upd ret <<<"$row"
      echo "$t,$upd,$steps,$ret" >>"$out/train.csv"
      echo "  $t s: evaluation $upd,$steps,$ret"
      if python3 -c "import sys; sys.exit(0 if $ret >= $bar else 1)"; then train_s=$t train_row="$upd,$steps,$ret"; break; fi
    fi
  fi
  python3 -c "import sys; sys.exit(0 if $t < $timeout else 1)" || break
  sleep 1
done
kill "$train" 2>/dev/null || true
wait "$train" 2>/dev/null || true

echo
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
printf '%-34s %10s %10s %10s %12s\n' "to the first evaluation >= $bar" seconds updates "env steps" return
printf '%-34s %10s %10s %10s %12s\n' "compose stack (4 actors)" "${stack_s:-> $timeout}" \
  "$(cut -d, -f1 <<<"${stack_row:-,,}")" "$(cut -d, -f2 <<<"${stack_row:-,,}")" "$(cut -d, -f3 <<<"${stack_row:-,,}" | cut -c1-8)"
printf '%-34s %10s %10s %10s %12s\n' "hippo train" "${train_s:-> $timeout}" \
  "$(cut -d, -f1 <<<"${train_row:-,,}")" "$(cut -d, -f2 <<<"${train_row:-,,}")" "$(cut -d, -f3 <<<"${train_row:-,,}" | cut -c1-8)"
echo "stack learner at the end: ${ups:-?} updates/s"
