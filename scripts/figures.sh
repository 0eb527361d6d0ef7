#!/usr/bin/env bash
# Redraws every learning-curve figure of docs/results.md and docs/experiments/watermaze.md from the
# committed CSVs in results/ (`./hippo figures` runs it). Water-maze trajectories are redrawn where their
# CSV is committed (`hippo eval RUN --trajectories-csv FILE`); the older trajectory figures and the frame
# strips need the runs' checkpoints (`hippo eval RUN --trajectories FILE.png`, `--frames FILE.png`) and
# are not redrawn here.
# Usage: scripts/figures.sh HIPPO_BINARY [OUT_DIR]   (OUT_DIR defaults to results/, in place)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
hippo=${1:?usage: scripts/figures.sh HIPPO_BINARY [OUT_DIR]}
out=${2:-results}
mkdir -p "$out/watermaze" "$out/cartpole" "$out/reacher" "$out/gripper" "$out/chaos"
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
reacher=("RDPG-LSTM, 0.1 updates per step=$R/reacher-a-lstm-seed1.eval.csv"
  "RDPG-LSTM, 0.025 updates per step=$R/reacher-b-lstm-seed1.eval.csv"
  "DDPG, full state (oracle), 0.1=$R/reacher-a-full-ddpg-seed1.eval.csv")
plot "${reacher[@]}" --dashed "DDPG, full state (oracle), 0.1" \
  --title "reacher (target seen once): evaluation return, seed 1" --out "$out/reacher/return-search.png"
plot "${reacher[@]}" --dashed "DDPG, full state (oracle), 0.1" --metric success \
  --title "reacher: success rate, seed 1" --out "$out/reacher/success-search.png"

G=results/gripper
gripper=("RDPG-LSTM=$G/gripper-lstm-seed1.eval.csv" "DDPG, full state (oracle)=$G/gripper-full-ddpg-seed1.eval.csv")
plot "${gripper[@]}" --dashed "DDPG, full state (oracle)" \
  --title "gripper (home seen once): evaluation return, seed 1" --out "$out/gripper/return-search.png"
plot "${gripper[@]}" --dashed "DDPG, full state (oracle)" --metric success \
  --title "gripper: success rate, seed 1" --out "$out/gripper/success-search.png"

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

replay=("0.1 updates per env step, seed 1=$W/watermaze-rdpg-skip-fb5-twin-tn02-seed1.checkpoints.csv"
  "0.05, seed 1=$W/watermaze-rdpg-u05-seed1.checkpoints.csv"
  "0.025, seed 1=$W/watermaze-rdpg-u025-seed1.checkpoints.csv"
  "0.025, seed 2=$W/watermaze-rdpg-u025-seed2.checkpoints.csv"
  "0.025, seed 3=$W/watermaze-rdpg-u025-seed3.checkpoints.csv"
  "DDPG, 0.025, seed 1=$W/watermaze-ddpg-u025-seed1.checkpoints.csv")
plot "${replay[@]}" --metric attempt2-paired --out $o/attempt2-paired-replay.png
plot "${replay[@]}" --metric attempt3-paired --out $o/attempt3-paired-replay.png
plot "${replay[@]}" --metric return --out $o/return-replay.png
plot "${replay[@]}" --metric attempt2-paired --x updates --out $o/attempt2-paired-replay-updates.png

td3=("twin critics=$W/watermaze-rdpg-skip-fb5-twin-seed1.checkpoints.csv"
  "twin critics + target policy smoothing 0.2=$W/watermaze-rdpg-skip-fb5-twin-tn02-seed1.checkpoints.csv"
  "twin critics + critic LSTM 128=$W/watermaze-rdpg-skip-fb5-twin-c128-seed1.checkpoints.csv"
  "DDPG=$W/watermaze-ddpg-seed0.checkpoints.csv")
plot "${td3[@]}" --metric attempt2-paired --out $o/attempt2-paired-td3.png
plot "${td3[@]}" --metric attempt3-paired --out $o/attempt3-paired-td3.png
plot "${td3[@]}" --metric return --out $o/return-td3.png

noise=("twin critics, OU sigma 0.3=$W/watermaze-rdpg-skip-fb5-twin-seed1.checkpoints.csv"
  "twin critics, OU sigma 0.3=$W/watermaze-rdpg-skip-fb5-twin-seed2.checkpoints.csv"
  "twin critics, OU sigma 0.15=$W/watermaze-rdpg-skip-fb5-twin-ou015-seed1.checkpoints.csv"
  "twin critics, OU sigma 0.15=$W/watermaze-rdpg-skip-fb5-twin-ou015-seed2.checkpoints.csv"
  "DDPG=$W/watermaze-ddpg-seed0.checkpoints.csv")
plot "${noise[@]}" --metric attempt2-paired --out $o/attempt2-paired-noise.png
plot "${noise[@]}" --metric attempt3-paired --out $o/attempt3-paired-noise.png
plot "${noise[@]}" --metric return --out $o/return-noise.png

twin=("RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed2.checkpoints.csv"
  "RDPG skip + forget_bias 5, seed 1=$W/watermaze-rdpg-skip-fb5-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 5 + twin critics=$W/watermaze-rdpg-skip-fb5-twin-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 5 + twin critics=$W/watermaze-rdpg-skip-fb5-twin-seed2.checkpoints.csv"
  "DDPG=$W/watermaze-ddpg-seed0.checkpoints.csv")
plot "${twin[@]}" --metric attempt2-paired --out $o/attempt2-paired-twin.png
plot "${twin[@]}" --metric attempt3-paired --out $o/attempt3-paired-twin.png
plot "${twin[@]}" --metric return --out $o/return-twin.png
plot "${twin[@]}" --metric success --out $o/success-twin.png

gates=("RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed2.checkpoints.csv"
  "RDPG skip + forget_bias 5, seed 1=$W/watermaze-rdpg-skip-fb5-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 5, seed 2=$W/watermaze-rdpg-skip-fb5-seed2.checkpoints.csv"
  "RDPG skip + chrono 200, seed 1=$W/watermaze-rdpg-skip-chrono200-seed1.checkpoints.csv"
  "DDPG=$W/watermaze-ddpg-seed0.checkpoints.csv")
plot "${gates[@]}" --metric attempt2-paired --out $o/attempt2-paired-gates.png
plot "${gates[@]}" --metric attempt3-paired --out $o/attempt3-paired-gates.png
plot "${gates[@]}" --metric success --out $o/success-gates.png

fb3=("RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed2.checkpoints.csv"
  "RSVG(0) skip + forget_bias 3, seed 1=$W/watermaze-rsvg0-skip-fb3-seed1.checkpoints.csv"
  "RSVG(0) skip + forget_bias 3, seed 2=$W/watermaze-rsvg0-skip-fb3-seed2.checkpoints.csv"
  "RDPG, rnn_lr_scale 0.3=$W/watermaze-rdpg-skip-fb3-rnnlr03-seed1.checkpoints.csv"
  "DDPG=$W/watermaze-ddpg-seed0.checkpoints.csv")
plot "${fb3[@]}" --metric attempt2-paired --out $o/attempt2-paired.png
plot "${fb3[@]}" --metric attempt3-paired --out $o/attempt3-paired.png

plot "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed0.eval.csv" \
  "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed1.eval.csv" \
  "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed2.eval.csv" \
  "RSVG(0) skip + forget_bias 3, seed 1=$W/watermaze-rsvg0-skip-fb3-seed1.eval.csv" \
  "RSVG(0) skip + forget_bias 3, seed 2=$W/watermaze-rsvg0-skip-fb3-seed2.eval.csv" \
  "DDPG=$W/watermaze-ddpg-seed0.eval.csv" --out $o/return-skip-fb3.png

seed0=(RDPG=$W/watermaze-rdpg-seed0.eval.csv RDPG-lr1e-3-u0.1=$W/watermaze-rdpg-lr1e-3-u01-seed0.eval.csv
  RDPG-skip=$W/watermaze-rdpg-skip-seed0.eval.csv RDPG-skip-fb3=$W/watermaze-rdpg-skip-fb3-seed0.eval.csv
  DDPG=$W/watermaze-ddpg-seed0.eval.csv)
plot "${seed0[@]}" --title "water maze: evaluation return (seed 0)" --out $o/return.png
plot "${seed0[@]}" --metric attempt2-ratio --title "water maze: attempt 2 / attempt 1, mean of per-episode ratios" \
  --out $o/attempt2-ratio.png
plot "${seed0[@]}" --metric attempt2-of-means --title "water maze: mean attempt 2 / mean attempt 1 steps" \
  --out $o/attempt2-of-means.png

plot "DDPG (both feed-forward)=$W/watermaze-full-ddpg-seed0.eval.csv" \
  "RDPG, both LSTM, lr 1e-3=$W/watermaze-full-rdpg-lr1e-3-seed0.eval.csv" \
  "RDPG, both LSTM, lr 3e-4=$W/watermaze-full-rdpg-seed0.eval.csv" \
  "RDPG, both LSTM, chrono 100, lr 3e-4=$W/watermaze-full-rdpg-chrono-seed0.eval.csv" \
  "RDPG, FF actor + LSTM critic, lr 3e-4=$W/watermaze-full-rdpg-ffactor-seed0.eval.csv" \
  "RDPG, LSTM actor + FF critic, lr 3e-4=$W/watermaze-full-rdpg-ffcritic-seed0.eval.csv" \
  --title "water maze with the platform visible: DDPG against RDPG" --out $o/full-observation.png

# The chaos soak's timeline (docs/chaos.md), from its committed CSVs.
python3 scripts/chaos_timeline.py results/chaos "$out/chaos/timeline.svg"
