#!/usr/bin/env bash
# Redraws every figure of docs/results.md — the paper's figures, task by task, and the chaos soak's
# timeline — from the committed CSVs in results/ (`./hippo figures` runs it), with no training. Water-maze
# trajectories are redrawn where their CSV is committed (`hippo eval RUN --trajectories-csv FILE`); the
# others need the runs' checkpoints (`hippo eval RUN --trajectories FILE.png`) and are not redrawn here.
# The studies' figures (docs/experiments/) are scripts/study_figures.sh's.
# Usage: scripts/figures.sh HIPPO_BINARY [OUT_DIR]   (OUT_DIR defaults to results/, in place)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
hippo=${1:?usage: scripts/figures.sh HIPPO_BINARY [OUT_DIR]}
out=${2:-results}
mkdir -p "$out/watermaze" "$out/cartpole" "$out/reacher" "$out/gripper" "$out/chaos" "$out/pixel-pendulum" "$out/pixel-reacher" \
  "$out/gym-pendulum" "$out/gym-mujoco"
plot() { "$hippo" plot "$@" | sed 's/^/  /'; }

P=results/pendulum
plot DDPG=$P/pendulum-ddpg-seed0.eval.csv "DDPG, full state (oracle)=$P/pendulum-full-ddpg-seed0.eval.csv" \
  RDPG=$P/pendulum-rdpg-seed0.eval.csv RDPG=$P/pendulum-rdpg-seed1.eval.csv RDPG=$P/pendulum-rdpg-seed2.eval.csv \
  RSVG0=$P/pendulum-rsvg0-seed0.eval.csv RSVG0=$P/pendulum-rsvg0-seed1.eval.csv RSVG0=$P/pendulum-rsvg0-seed2.eval.csv \
  --dashed "DDPG, full state (oracle)" \
  --title "pendulum (angle only): evaluation return, 100 episodes" --out "$out/pendulum.png"

C=results/cartpole
cartpole=(RDPG-LSTM=$C/cartpole-lstm-seed1.eval.csv RDPG-LSTM=$C/cartpole-lstm-seed2.eval.csv
  RDPG-LSTM=$C/cartpole-lstm-seed3.eval.csv RDPG-RNN=$C/cartpole-rnn-seed1.eval.csv
  RDPG-RNN=$C/cartpole-rnn-seed2.eval.csv RDPG-RNN=$C/cartpole-rnn-seed3.eval.csv DDPG=$C/cartpole-ddpg-seed1.eval.csv DDPG=$C/cartpole-ddpg-seed2.eval.csv
  DDPG=$C/cartpole-ddpg-seed3.eval.csv
  "DDPG, full state (oracle)=$C/cartpole-full-ddpg-seed1.eval.csv")
plot "${cartpole[@]}" --band range --dashed "DDPG, full state (oracle)" \
  --title "cartpole from x, cos and sin: evaluation return" --out "$out/cartpole/return.png"
plot "${cartpole[@]}" --band range --dashed "DDPG, full state (oracle)" --metric success \
  --title "cartpole: success rate" --out "$out/cartpole/success.png"

R=results/reacher
reacher=()
for s in 1 2 3; do reacher+=(RDPG-LSTM=$R/reacher-lstm-seed$s.eval.csv); done
for s in 1 2 3; do reacher+=(DDPG=$R/reacher-ddpg-seed$s.eval.csv); done
reacher+=("DDPG, full state (oracle)=$R/reacher-full-ddpg-seed1.eval.csv")
plot "${reacher[@]}" --band range --dashed "DDPG, full state (oracle)" \
  --title "reacher (target seen once): evaluation return" --out "$out/reacher/return.png"
plot "${reacher[@]}" --band range --dashed "DDPG, full state (oracle)" --metric success \
  --title "reacher: within 0.02 m of the target at the last step" --out "$out/reacher/success.png"

G=results/gripper
gripper=(RDPG-LSTM=$G/gripper-lstm-seed1.eval.csv RDPG-LSTM=$G/gripper-lstm-seed2.eval.csv
  RDPG-LSTM=$G/gripper-lstm-seed3.eval.csv
  DDPG=$G/gripper-ddpg-seed1.eval.csv DDPG=$G/gripper-ddpg-seed2.eval.csv DDPG=$G/gripper-ddpg-seed3.eval.csv
  "DDPG, full state (oracle)=$G/gripper-full-ddpg-seed1.eval.csv")
plot "${gripper[@]}" --band range --dashed "DDPG, full state (oracle)" \
  --title "gripper (home seen once): evaluation return" --out "$out/gripper/return.png"
plot "${gripper[@]}" --band range --dashed "DDPG, full state (oracle)" --metric success \
  --title "gripper: the payload within 0.03 m of home at the last step" --out "$out/gripper/success.png"

W=results/watermaze
o=$out/watermaze
# The paper's figure 3, every agent with configs/watermaze-rdpg.toml: (a) return and attempt 2 / 1 against
# steps (RSVG(0) seed 1 holds only its 1 000-episode checkpoint evaluations); (b) the attempt bars at
# 800 k steps; (c-e) trajectories (RSVG(0)'s is a PNG from its run's checkpoint).
agents=(RDPG=$W/watermaze-rdpg-u025-seed1.eval.csv RDPG=$W/watermaze-rdpg-u025-seed2.eval.csv
  RDPG=$W/watermaze-rdpg-u025-seed3.eval.csv "RSVG(0)=$W/watermaze-rsvg0-u025-seed2.eval.csv"
  "RSVG(0)=$W/watermaze-rsvg0-u025-seed3.eval.csv"
  "RSVG(0), seed 1, 1 000 episodes each=$W/watermaze-rsvg0-u025-seed1.checkpoints.csv"
  DDPG=$W/watermaze-ddpg-rdpgrecipe-seed1.eval.csv DDPG=$W/watermaze-ddpg-rdpgrecipe-seed2.eval.csv
  DDPG=$W/watermaze-ddpg-rdpgrecipe-seed3.eval.csv)
plot "${agents[@]}" --band range --title "water maze, one recipe: evaluation return (100 episodes)" \
  --out $o/agents-return.png
plot "${agents[@]}" --band range --metric attempt2-paired \
  --title "water maze, one recipe: attempt 2 / attempt 1 steps, same episodes" --out $o/agents-attempt2.png
"$hippo" plot-attempts --at 800000 RDPG=$W/watermaze-rdpg-u025-seed1.test.csv \
  RDPG=$W/watermaze-rdpg-u025-seed2.checkpoints.csv RDPG=$W/watermaze-rdpg-u025-seed3.checkpoints.csv \
  "RSVG(0)=$W/watermaze-rsvg0-u025-seed1.checkpoints.csv" "RSVG(0)=$W/watermaze-rsvg0-u025-seed2.test.csv" \
  "RSVG(0)=$W/watermaze-rsvg0-u025-seed3.test.csv" DDPG=$W/watermaze-ddpg-rdpgrecipe-seed1.test.csv \
  DDPG=$W/watermaze-ddpg-rdpgrecipe-seed2.test.csv DDPG=$W/watermaze-ddpg-rdpgrecipe-seed3.test.csv \
  --title "water maze at 800 k steps: steps to the platform, relative to attempt 1" \
  --out $o/agents-attempts.png | sed 's/^/  /'
"$hippo" plot-trajectories $W/trajectories-rdpg-u025-seed1-800k-test.csv \
  --title "RDPG, seed 1: greedy test episodes at 800 k env steps" \
  --out $o/trajectories-rdpg-u025-seed1-800k-test.png | sed 's/^/  /'
"$hippo" plot-trajectories $W/trajectories-ddpg-rdpgrecipe-seed1-800k.csv \
  --title "DDPG, seed 1: greedy test episodes at 800 k env steps" \
  --out $o/trajectories-ddpg-rdpgrecipe-seed1-800k.png | sed 's/^/  /'

# The replay ratio (docs/results.md, the water maze's first figure).
source scripts/watermaze_replay_runs.sh
plot "${replay[@]}" --metric attempt2-paired --out $o/attempt2-paired-replay.png

# The paper's figure 4: learning from pixels alone.
X=results/pixel-pendulum
pendulum=()
for s in 1 2 3; do
  pendulum+=("RDPG, conv + LSTM, from one frame=$X/pixel-pendulum-rdpg-seed$s.eval.csv")
done
pendulum+=("DDPG, conv, feed-forward=$X/pixel-pendulum-ddpg-seed1.eval.csv")
for s in 0 1 2; do
  pendulum+=("RDPG from the angle (pendulum)=$P/pendulum-rdpg-seed$s.eval.csv")
done
plot "${pendulum[@]}" --band range --dashed "RDPG from the angle (pendulum)" \
  --title "pixel pendulum (32x32 frames): evaluation return" --out "$out/pixel-pendulum/return.png"
plot "${pendulum[@]}" --band range --dashed "RDPG from the angle (pendulum)" --metric success \
  --title "pixel pendulum: upright at the last step" --out "$out/pixel-pendulum/success.png"
Y=results/pixel-reacher
reacher=("RDPG, conv + LSTM=$Y/pixel-reacher-rdpg-seed1.eval.csv" "RDPG, conv + LSTM=$Y/pixel-reacher-rdpg-seed2.eval.csv"
  "RDPG, conv + LSTM=$Y/pixel-reacher-rdpg-seed3.eval.csv" "DDPG, conv, feed-forward=$Y/pixel-reacher-ddpg-seed1.eval.csv")
plot "${reacher[@]}" --band range --title "pixel reacher (target in frames 1-5 only): evaluation return" \
  --out "$out/pixel-reacher/return.png"
plot "${reacher[@]}" --band range --metric success --title "pixel reacher: the right target reached" \
  --out "$out/pixel-reacher/success.png"

# Gymnasium's Pendulum-v1 through Python actors (scripts/gym_train.py), cos and sin only; the runs of
# configs/gym/pendulum-p-rdpg-decay.toml and of scripts/sb3_pendulum.py beside them where committed.
Q=results/gym-pendulum
gym=()
for s in 1 2 3; do gym+=("RDPG-LSTM=$Q/pendulum-p-rdpg-seed$s.eval.csv"); done
for f in $Q/pendulum-p-rdpg-decay-seed*.eval.csv; do [[ -f $f ]] && gym+=("RDPG-LSTM, 2x updates + lr decay=$f"); done
for s in 1 2 3; do gym+=("DDPG=$Q/pendulum-p-ddpg-seed$s.eval.csv"); done
for f in $Q/sb3-recurrent-ppo-seed*.eval.csv; do [[ -f $f ]] && gym+=("SB3 RecurrentPPO=$f"); done
plot "${gym[@]}" --band range --title "Gymnasium Pendulum-v1, cos and sin only (Python actors): evaluation return" \
  --out "$out/gym-pendulum/pendulum-p.png"
gym=()
for s in 1 2 3; do gym+=("RDPG-LSTM=$Q/pendulum-v-rdpg-seed$s.eval.csv"); done
for s in 1 2 3; do gym+=("DDPG=$Q/pendulum-v-ddpg-seed$s.eval.csv"); done
plot "${gym[@]}" --band range --title "Pendulum-v1, velocity only: eval return (band: range over seeds)" \
  --out "$out/gym-pendulum/pendulum-v.png"

# Gymnasium's InvertedDoublePendulum-v5 from positions only, through Python actors: episodes that terminate.
M=results/gym-mujoco
plot "RDPG-LSTM, 1 update / 4 steps=$M/idp-p-rdpg-seed1.eval.csv" "DDPG, 1 update / 4 steps=$M/idp-p-ddpg-seed1.eval.csv" \
  "RDPG-LSTM, 1 update / 20 steps=$M/idp-p-rdpg-u20-seed1.eval.csv" "DDPG, 1 update / 20 steps=$M/idp-p-ddpg-u20-seed1.eval.csv" \
  --title "InvertedDoublePendulum-v5, positions only (band: std over 20 episodes)" \
  --out "$out/gym-mujoco/inverted-double-pendulum-p.png"

# The chaos soak's timeline (docs/chaos.md), from its committed CSVs.
python3 scripts/chaos_timeline.py results/chaos "$out/chaos/timeline.svg"
