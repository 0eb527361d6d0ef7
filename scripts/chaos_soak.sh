#!/usr/bin/env bash
# The chaos soak: the compose stack (deploy/docker-compose.yml with deploy/chaos.yml) under a random
# fault every 1 to 2 minutes, then an audit of everything the actors were told was stored.
#
#   scripts/chaos_soak.sh [--minutes M] [--out DIR] [--seed S] [--samples-per-insert R] [--tag TAG] [--keep]
#
#   --minutes  length of the fault phase (default 30)
#   --out      folder for the run (default runs/chaos-soak); it must not exist yet. It ends up holding
#              replay's log, the learner's run folder, the actors' ack logs, faults.csv (one row a
#              fault, with its time to recover), timeline.csv (the service every 5 s) and its drawing
#              timeline.svg, logs/, audit.txt and summary.json
#   --seed     seeds the choice and timing of the faults (default: random, printed)
#   --samples-per-insert  replay's rate limiter (default: the stack's own, 800 with a tolerance of 1 600;
#              a lower ratio, with a tolerance of 1 000 episodes, lets more episodes through, so that
#              every actor is acknowledged again soon after a fault)
#   --tag      image tag (default local: build the images first with ./hippo images)
#   --keep     leave the stack running at the end (default: stopped and removed; the folder stays)
#
# Faults, in turns drawn from a shuffled deck so that each kind comes up equally often: kill -9 of an
# actor's, replay's or the learner's process (docker restarts the container), a paused container (10 to
# 40 s), every actor cut off the backend network (20 to 60 s), and one byte flipped in the middle of
# replay's log while replay is stopped (it must come back with every episode but the one that byte
# held, and report that one). After each, the time to recover is
# measured: every container running, every actor acknowledged an episode again, and the learner's updates
# rising again. At the end the actors are stopped (they send what they hold), and `hippo-replay audit` checks
# replay's log against the ack logs: every acknowledged (actor_id, seq) stored or evicted by the FIFO,
# none stored twice. Each learner restart must resume from its newest checkpoint (update count and
# snapshot version), and each replay restart must hold at least the episodes it held before the kill.
# Exit status 1 when any of that fails. Run as root (the kills go to the processes inside the
# containers, as a crash would).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
root=$PWD

minutes=30 out=runs/chaos-soak seed=$((RANDOM * 32768 + RANDOM)) tag=local keep=0 spi=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --minutes) minutes=${2:?--minutes needs a value}; shift 2 ;;
    --out) out=${2:?--out needs a value}; shift 2 ;;
    --seed) seed=${2:?--seed needs a value}; shift 2 ;;
    --samples-per-insert) spi=${2:?--samples-per-insert needs a value}; shift 2 ;;
    --tag) tag=${2:?--tag needs a value}; shift 2 ;;
    --keep) keep=1; shift ;;
    -h|--help) sed -n '2,32p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "chaos_soak: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
[[ $minutes =~ ^[0-9]+$ && $minutes -ge 1 ]] || { echo "chaos_soak: --minutes must be a whole number >= 1, got '$minutes'" >&2; exit 2; }
[[ $seed =~ ^[0-9]+$ ]] || { echo "chaos_soak: --seed must be a whole number, got '$seed'" >&2; exit 2; }
[[ $EUID -eq 0 ]] || { echo "chaos_soak: run as root (it sends SIGKILL to the containers' processes)" >&2; exit 2; }
for tool in docker docker-compose jq python3; do
  command -v "$tool" >/dev/null || { echo "chaos_soak: $tool not found" >&2; exit 2; }
done
for role in replay learner actor; do
  docker image inspect "hippo/$role:$tag" >/dev/null 2>&1 \
    || { echo "chaos_soak: image hippo/$role:$tag missing; build it with ./hippo images --tag $tag" >&2; exit 2; }
done
[[ ! -e $out ]] || { echo "chaos_soak: $out exists; remove it or give another --out" >&2; exit 2; }

scripts/setup.sh
cargo build --release --locked --quiet -p cli --bin hippo -p replay --bin hippo-replay
hippo=$root/target/release/hippo
hippo_replay=$root/target/release/hippo-replay

mkdir -p "$out"/{replay,learner,acks,logs}
out=$(cd "$out" && pwd)
# The services run as uid 10001; the folders they write are theirs.
chown 10001:10001 "$out"/{replay,learner,acks}

free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
RP=$(free_port) LP=$(free_port) MP=$(free_port) RMP=$(free_port)
project=hippo-chaos-$$
env_file=$out/compose.env
cat >"$env_file" <<EOF
HIPPO_TOKEN=$(head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n')
HIPPO_TAG=$tag
HIPPO_ENV_FILE=$env_file
HIPPO_CHAOS_DIR=$out
HIPPO_REPLAY_PORT=$RP
HIPPO_LEARNER_PORT=$LP
HIPPO_METRICS_PORT=$MP
HIPPO_REPLAY_METRICS_PORT=$RMP
HIPPO_REPLAY_CAPACITY_STEPS=20000000
HIPPO_CHECKPOINT_EVERY_ENV_STEPS=800
EOF
if [[ -n $spi ]]; then
  printf 'HIPPO_REPLAY_SAMPLES_PER_INSERT=%s\nHIPPO_REPLAY_SPI_TOLERANCE=1000\n' "$spi" >>"$env_file"
fi
# The files the soak ran, kept with its results (and safe from edits to deploy/ while it runs).
cp deploy/docker-compose.yml deploy/chaos.yml "$out/"
compose() { docker-compose -p "$project" -f "$out/docker-compose.yml" -f "$out/chaos.yml" --env-file "$env_file" "$@"; }
status() { timeout 10 "$hippo" status --learner "http://127.0.0.1:$LP" --replay "http://127.0.0.1:$RP" --json 2>/dev/null; }
now() { date +%s.%N; }
elapsed() { python3 -c "print(f'{$2 - $1:.1f}')"; }
containers() { compose ps -q "$@"; }
all_running() {
  local c
  for c in $(containers); do
    [[ $(docker inspect -f '{{.State.Status}}' "$c") == running ]] || return 1
  done
}
# SIGKILL to the service's process (the child of the container's init), as a crash would deliver it.
kill9() {
  local pid child
  pid=$(docker inspect -f '{{.State.Pid}}' "$1")
  child=$(pgrep -P "$pid" | head -n 1 || true)
  kill -9 "${child:-$pid}"
}
pick() { local a=("$@"); echo "${a[RANDOM % ${#a[@]}]}"; }
between() { echo $(($1 + RANDOM % ($2 - $1 + 1))); }
# Actors whose ack log grew since the time $1 (each actor process writes a file of its own).
# Actors acknowledged an episode since $1: ack logs written since then and not empty (a restarted actor's
# new log exists from its start, empty until its first acknowledgement).
acking_since() { find "$out/acks" -name '*.log' -newermt "@$1" -size +0c | wc -l; }
# Waits until every container runs, every actor has been acknowledged an episode since the fault ended,
# and the learner's updates rose past their first reading after it: prints the seconds since $1, or
# fails after 10 minutes.
wait_recovered() {
  local from=$1 s upd0="" deadline=$((SECONDS + 600))
  while ((SECONDS < deadline)); do
    if all_running && s=$(status); then
      local upd actors
      upd=$(jq '.learner.updates' <<<"$s") actors=$(containers actor actor-grpc | wc -l)
      if [[ -z $upd0 ]]; then
        upd0=$upd
      elif ((upd > upd0 && $(acking_since "$from") >= actors)); then
        elapsed "$from" "$(now)"
        return 0
      fi
    fi
    sleep 1
  done
  return 1
}

cleanup() {
  kill "${sampler:-}" 2>/dev/null || true
  for c in $(containers 2>/dev/null); do docker unpause "$c" >/dev/null 2>&1 || true; done
  compose logs --no-color --timestamps >"$out/logs/compose.log" 2>&1 || true
  if ((keep == 0)); then compose down -v --remove-orphans -t 20 >/dev/null 2>&1 || true; fi
}
trap cleanup EXIT

echo "chaos soak: seed $seed, $minutes minutes of faults, project $project, folder $out"
RANDOM=$seed
compose up -d --scale actor=2 --scale actor-grpc=2 >"$out/logs/up.log" 2>&1
echo "waiting for the stack to train"
wait_recovered "$(now)" >/dev/null || { echo "chaos_soak: the stack did not start training within 10 minutes" >&2; exit 1; }

t_start=$(now)
sampler_loop() {
  echo "seconds,updates,snapshot_version,last_checkpoint_updates,replay_episodes,inserted_episodes,acked"
  while true; do
    local s acked t
    t=$(elapsed "$t_start" "$(now)")
    acked=$(cat "$out"/acks/*.log 2>/dev/null | wc -l)
    if s=$(status); then
      jq -r --arg t "$t" --arg a "$acked" '[($t | tonumber), .learner.updates, .learner.snapshot_version,
        .learner.last_checkpoint_updates, .replay.episodes, .replay.inserted_episodes, ($a | tonumber)] | @csv' <<<"$s"
    else
      echo "$t,,,,,,$acked"
    fi
    sleep 5
  done
}
sampler_loop >"$out/timeline.csv" &
sampler=$!

echo "seconds,fault,target,held_s,recovered_s,detail" >"$out/faults.csv"
kinds=(kill-actor kill-replay kill-learner pause netcut flip-log)
deck=()
failures=0
end=$((SECONDS + minutes * 60))
while ((SECONDS + 60 < end)); do
  sleep "$(between 60 120)"
  ((SECONDS < end)) || break
  if ((${#deck[@]} == 0)); then
    deck=("${kinds[@]}")
    for ((i = ${#deck[@]} - 1; i > 0; i--)); do
      j=$((RANDOM % (i + 1))) && tmp=${deck[i]} && deck[i]=${deck[j]} && deck[j]=$tmp
    done
  fi
  kind=${deck[0]} && deck=("${deck[@]:1}")
  at=$(elapsed "$t_start" "$(now)") held=0 detail="" target=""
  before=$(status || echo '{}')
  case "$kind" in
    kill-actor)
      c=$(pick $(containers actor actor-grpc))
      target=$(docker inspect -f '{{.Name}}' "$c" | tr -d /)
      kill9 "$c"
      t_end=$(now) ;;
    kill-replay)
      c=$(containers replay) target=replay
      kill9 "$c"
      t_end=$(now) ;;
    kill-learner)
      c=$(containers learner) target=learner since=$(date +%s)
      kill9 "$c"
      t_end=$(now) ;;
    pause)
      c=$(pick $(containers replay) $(containers learner) $(containers actor actor-grpc))
      target=$(docker inspect -f '{{.Name}}' "$c" | tr -d /)
      held=$(between 10 40)
      docker pause "$c" >/dev/null && sleep "$held" && docker unpause "$c" >/dev/null
      t_end=$(now) ;;
    flip-log)
      # Stopped as an operator would (SIGTERM; the restart policy leaves a stopped container alone),
      # one byte flipped halfway through the log, started again.
      c=$(containers replay) target=replay
      docker stop -t 30 "$c" >/dev/null
      log=$out/replay/replay/episodes.log
      byte=$(($(stat -c %s "$log") / 2))
      python3 -c 'import sys; f = open(sys.argv[1], "r+b"); f.seek(int(sys.argv[2])); b = f.read(1); f.seek(int(sys.argv[2])); f.write(bytes([b[0] ^ 0x10]))' "$log" "$byte"
      docker start "$c" >/dev/null
      detail="byte $byte of $(stat -c %s "$log")"
      t_end=$(now) ;;
    netcut)
      net=${project//-/}_backend
      docker network inspect "$net" >/dev/null 2>&1 || net=${project}_backend
      target="every actor off $net"
      held=$(between 20 60)
      cut=$(containers actor actor-grpc)
      for c in $cut; do docker network disconnect "$net" "$c"; done
      sleep "$held"
      for c in $cut; do docker network connect "$net" "$c"; done
      t_end=$(now) ;;
  esac
  if recovered=$(wait_recovered "$t_end"); then :; else recovered="" failures=$((failures + 1)); fi
  after=$(status || echo '{}')
  case "$kind" in
    kill-learner)
      # The restarted learner's "resumed" line: the checkpoint's update count and snapshot version.
      line=$(docker logs --since "$since" "$(containers learner)" 2>&1 | grep ' resumed ' | tail -n 1 || true)
      r_upd=$(sed -n 's/.* updates=\([0-9]*\).*/\1/p' <<<"$line") r_ver=$(sed -n 's/.* version=\([0-9]*\).*/\1/p' <<<"$line")
      ckpt=$(jq '.learner.last_checkpoint_updates // empty' <<<"$before") upd=$(jq '.learner.updates // empty' <<<"$before")
      detail="killed at update ${upd:-?} (checkpoint ${ckpt:-?}); resumed at update ${r_upd:-none} version ${r_ver:-none}"
      if [[ $ckpt == 0 && -z $r_upd ]]; then
        detail="killed at update ${upd:-?} before its first checkpoint; started afresh"
      elif [[ -z $r_upd || -z $ckpt ]] || ((r_upd < ckpt || r_upd > upd)); then
        detail="$detail: NOT RESUMED FROM ITS CHECKPOINT" failures=$((failures + 1))
      fi ;;
    kill-replay)
      held_before=$(jq '.replay.episodes // empty' <<<"$before") held_after=$(jq '.replay.episodes // empty' <<<"$after")
      detail="held ${held_before:-?} episodes before, ${held_after:-?} after the restart"
      if [[ -z $held_before || -z $held_after ]] || ((held_after < held_before)); then
        detail="$detail: EPISODES MISSING" failures=$((failures + 1))
      fi ;;
    flip-log)
      # The damaged record's episode is the one loss allowed, and it must be reported by its key.
      held_before=$(jq '.replay.episodes // empty' <<<"$before") held_after=$(jq '.replay.episodes // empty' <<<"$after")
      damaged=$(jq '.replay.damaged_records // 0' <<<"$after")
      # (Python, not jq: jq reads numbers as doubles, and actor ids are 64-bit.)
      keys=$(python3 -c 'import json, sys; print(json.dumps((json.loads(sys.stdin.read() or "{}").get("replay") or {}).get("damaged_keys", [])))' <<<"$after")
      detail="$detail: held ${held_before:-?} episodes before, ${held_after:-?} after; $damaged damaged records, lost $keys"
      if [[ -z $held_before || -z $held_after ]] || ((held_after + damaged < held_before || damaged < 1)); then
        detail="$detail: EPISODES MISSING OR DAMAGE UNREPORTED" failures=$((failures + 1))
      fi ;;
  esac
  echo "$at,$kind,$target,$held,${recovered:-never},\"$detail\"" >>"$out/faults.csv"
  echo "  $(printf '%7.0f' "$at") s  $kind $target${held:+ (${held} s)}: recovered in ${recovered:-NEVER} s${detail:+; $detail}"
done

echo "faults over; stopping the actors (they send what they hold), then replay and the learner"
final=$(status || echo '{}')
kill "$sampler" 2>/dev/null || true
compose stop -t 60 actor actor-grpc >/dev/null 2>&1
compose stop -t 30 learner replay >/dev/null 2>&1
set +e
"$hippo_replay" audit --data-dir "$out/replay/replay" --acks "$out/acks" | tee "$out/audit.txt"
"$hippo_replay" audit --data-dir "$out/replay/replay" --acks "$out/acks" --json >"$out/audit.json"
audit_rc=$?
set -e
((audit_rc == 0)) || failures=$((failures + 1))

python3 - "$out" "$seed" "$minutes" "$failures" "$final" <<'EOF'
import csv, json, statistics, sys
out, seed, minutes, failures, final = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
faults = list(csv.DictReader(open(f"{out}/faults.csv")))
audit = json.load(open(f"{out}/audit.json"))
final = json.loads(final or "{}")
kinds = {}
for f in faults:
    k = kinds.setdefault(f["fault"], {"count": 0, "recovered_s": []})
    k["count"] += 1
    if f["recovered_s"] != "never":
        k["recovered_s"].append(float(f["recovered_s"]))
for k in kinds.values():
    r = k.pop("recovered_s")
    k.update(recovered=len(r), median_recovery_s=statistics.median(r) if r else None, max_recovery_s=max(r) if r else None)
summary = {
    "seed": seed, "minutes": minutes, "faults": len(faults), "by_kind": kinds,
    "acknowledged": audit["acknowledged"], "actors": audit["actors"], "stored": audit["acknowledged_logged"],
    "evicted": audit["evicted"], "lost": len(audit["lost"]), "duplicates": len(audit["duplicates"]),
    "lost_to_damage": len(audit.get("lost_to_damage", [])), "damaged_records": audit.get("damaged_records", 0),
    "resends_stored_once": (final.get("replay") or {}).get("resends_stored_once"),
    "refused": (final.get("replay") or {}).get("refused"),
    "learner_updates": final.get("learner", {}).get("updates"),
    "snapshot_version": final.get("learner", {}).get("snapshot_version"),
    "failures": failures,
}
json.dump(summary, open(f"{out}/summary.json", "w"), indent=2)
print(f"\n{len(faults)} faults in {minutes} min (seed {seed}):")
for name, k in sorted(kinds.items()):
    med = "-" if k["median_recovery_s"] is None else f'{k["median_recovery_s"]:.1f}'
    mx = "-" if k["max_recovery_s"] is None else f'{k["max_recovery_s"]:.1f}'
    print(f"  {name:<13} {k['count']:>3}  recovered {k['recovered']}/{k['count']}, median {med} s, max {mx} s")
print(f"acknowledged {summary['acknowledged']} episodes from {summary['actors']} actors; stored {summary['stored']}, "
      f"evicted {summary['evicted']}, lost {summary['lost']}, stored twice {summary['duplicates']}, "
      f"lost to damage {summary['lost_to_damage']} ({summary['damaged_records']} damaged records)")
print(f"replay stored {summary['resends_stored_once']} resends once and refused {summary['refused']}")
print("PASS" if failures == 0 else f"FAIL: {failures} check(s) failed (faults.csv, audit.txt)")
EOF
python3 scripts/chaos_timeline.py "$out" >/dev/null
echo "timeline: $out/timeline.svg"
((failures == 0))
