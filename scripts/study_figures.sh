#!/usr/bin/env bash
# Redraws every curve of the studies in docs/experiments/ (the water maze's recipe search, the reacher's
# and the gripper's runs, the pixel pendulum's replay ratio, the pixel reacher's learning-rate
# decay) from the committed CSVs (`./hippo figures --studies` runs it), with no training. Frame strips and the trajectories without a committed
# CSV need the runs' checkpoints and are not redrawn here. The results page's figures are
# scripts/figures.sh's.
# Usage: scripts/study_figures.sh HIPPO_BINARY [OUT_DIR]   (OUT_DIR defaults to docs/experiments/, in place)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
hippo=${1:?usage: scripts/study_figures.sh HIPPO_BINARY [OUT_DIR]}
out=${2:-docs/experiments}
mkdir -p "$out/watermaze" "$out/reacher" "$out/gripper" "$out/pixel-pendulum" "$out/pixel-reacher"
plot() { "$hippo" plot "$@" | sed 's/^/  /'; }

R=docs/experiments/reacher
reacher=("RDPG-LSTM, 0.1 updates per step=$R/reacher-a-lstm-seed1.eval.csv"
  "RDPG-LSTM, 0.025 updates per step=$R/reacher-b-lstm-seed1.eval.csv"
  "RDPG-LSTM, critic reads the first target=$R/reacher-c-lstm-first-seed1.eval.csv"
  "RDPG-LSTM, critic reads the first target, chrono 80=$R/reacher-d-lstm-first-chrono-seed1.eval.csv"
  "RDPG-LSTM, run e (decay from 300 k)=$R/reacher-e-lstm-seed1.eval.csv"
  "RDPG-LSTM, run e, forget_bias 8=$R/reacher-f-lstm-fb8-seed1.eval.csv"
  "RDPG-LSTM, run e, actor LSTM 128=$R/reacher-g-lstm-h128-seed1.eval.csv"
  "DDPG, full state (oracle), 0.1=$R/reacher-a-full-ddpg-seed1.eval.csv")
plot "${reacher[@]}" --dashed "DDPG, full state (oracle), 0.1" \
  --title "reacher (target seen once): evaluation return, seed 1" --out "$out/reacher/return-search.png"
plot "${reacher[@]}" --dashed "DDPG, full state (oracle), 0.1" --metric success \
  --title "reacher: success rate, seed 1" --out "$out/reacher/success-search.png"

# The reacher's positions scaled in the input (run h, the preset's runs on results/) against run e,
# unscaled, three seeds each, beside both oracles and the LSTM that sees the target at every step (run i).
scale=()
for s in 1 2 3; do scale+=("RDPG-LSTM, unscaled (run e), seed $s=$R/reacher-e-lstm-seed$s.eval.csv"); done
for s in 1 2 3; do scale+=("RDPG-LSTM, positions x5, seed $s=results/reacher/reacher-lstm-seed$s.eval.csv"); done
scale+=("RDPG-LSTM, positions x10, seed 1=$R/reacher-j-scale10-seed1.eval.csv"
  "RDPG-LSTM, target in every observation=$R/reacher-i-lstm-full-seed1.eval.csv"
  "oracle, unscaled=$R/reacher-e-full-ddpg-seed1.eval.csv"
  "oracle, positions x5=results/reacher/reacher-full-ddpg-seed1.eval.csv")
plot "${scale[@]}" --dashed "oracle, unscaled" --dashed "oracle, positions x5" \
  --title "reacher: the positions scaled x5 in the input, evaluation return" --out "$out/reacher/return-scale.png"
plot "${scale[@]}" --dashed "oracle, unscaled" --dashed "oracle, positions x5" --metric success \
  --title "reacher: the positions scaled x5 in the input, success rate" --out "$out/reacher/success-scale.png"

# The reacher's budget: the preset's 600 k steps (run h, its seeds 2 and 3) against 1 M steps with the
# decay over the second half (run k, the same seeds), beside the oracle.
budget=()
for s in 2 3; do budget+=("RDPG-LSTM, 600 k steps (run h), seed $s=results/reacher/reacher-lstm-seed$s.eval.csv"); done
for s in 2 3; do budget+=("RDPG-LSTM, 1 M steps (run k), seed $s=$R/reacher-k-1m-lstm-seed$s.eval.csv"); done
budget+=("oracle, 600 k steps=results/reacher/reacher-full-ddpg-seed1.eval.csv")
plot "${budget[@]}" --dashed "oracle, 600 k steps" \
  --title "reacher: 600 k against 1 M steps, evaluation return" --out "$out/reacher/return-budget.png"
plot "${budget[@]}" --dashed "oracle, 600 k steps" --metric success \
  --title "reacher: 600 k against 1 M steps, success rate" --out "$out/reacher/success-budget.png"

G=docs/experiments/gripper
gripper=("RDPG-LSTM, contact alone=$G/gripper-lstm-seed1.eval.csv"
  "DDPG, full state (oracle), contact alone=$G/gripper-full-ddpg-seed1.eval.csv"
  "RDPG-LSTM=$G/adhesion-lstm-seed1.eval.csv"
  "DDPG, same observations=$G/adhesion-ddpg-seed1.eval.csv"
  "DDPG, full state (oracle)=$G/adhesion-full-ddpg-seed1.eval.csv"
  "the oracle, OU sigma 0.15=$G/adhesion-full-ddpg-ou015-seed1.eval.csv"
  "the oracle, 0.25 updates per step=$G/adhesion-full-ddpg-u025-seed1.eval.csv"
  "the oracle, sigma 0.15, positions x5=$G/adhesion-full-ddpg-scale5-ou015-seed1.eval.csv"
  "the oracle, held until both fingers open=results/gripper/gripper-full-ddpg-seed1.eval.csv")
plot "${gripper[@]}" --dashed "DDPG, full state (oracle)" \
  --title "gripper (home seen once): evaluation return, seed 1" --out "$out/gripper/return-search.png"
plot "${gripper[@]}" --dashed "DDPG, full state (oracle)" --metric success \
  --title "gripper: success rate, seed 1" --out "$out/gripper/success-search.png"

# The pixel pendulum's replay ratio: one update per 4 steps (the preset's ratio, its 50 k-step runs)
# against one per 10.
Q=docs/experiments/pixel-pendulum
ratio=()
for s in 1 2 3; do
  ratio+=("one update per 4 steps=$Q/pixel-pendulum-rdpg-50k-seed$s.eval.csv")
done
for s in 1 2 3; do
  ratio+=("one update per 10 steps=$Q/pixel-pendulum-rdpg-r0.1-seed$s.eval.csv")
done
# Seeds 1 and 3 of the lower ratio stopped at 40 k steps; seed 2, which ran to 80 k, is also drawn alone.
ratio+=("one update per 10 steps, seed 2=$Q/pixel-pendulum-rdpg-r0.1-seed2.eval.csv")
plot "${ratio[@]}" --band range --title "pixel pendulum: evaluation return against environment steps" \
  --out "$out/pixel-pendulum/return-replay.png"
plot "${ratio[@]}" --band range --x updates --title "pixel pendulum: evaluation return against updates" \
  --out "$out/pixel-pendulum/return-replay-updates.png"

# The pixel reacher's learning rates: constant (the first recipe) against decayed to a tenth over the
# second half of the run (the preset), three seeds each.
Y=results/pixel-reacher
Z=docs/experiments/pixel-reacher
decay=()
for s in 1 2 3; do
  decay+=("constant learning rates=$Z/pixel-reacher-rdpg-nodecay-seed$s.eval.csv")
done
for s in 1 2 3; do
  decay+=("decayed over updates 3 000-6 000=$Y/pixel-reacher-rdpg-seed$s.eval.csv")
done
plot "${decay[@]}" --band range --metric success --title "pixel reacher: the right target reached (100 episodes)" \
  --out "$out/pixel-reacher/success-decay.png"
plot "${decay[@]}" --band range --title "pixel reacher: evaluation return" --out "$out/pixel-reacher/return-decay.png"

# The water maze's recipe search: W holds the runs the results page also shows, S the others.
W=results/watermaze
S=docs/experiments/watermaze
o=$out/watermaze
source scripts/watermaze_replay_runs.sh
plot "${replay[@]}" --metric attempt3-paired --out $o/attempt3-paired-replay.png
plot "${replay[@]}" --metric return --out $o/return-replay.png
plot "${replay[@]}" --metric attempt2-paired --x updates --out $o/attempt2-paired-replay-updates.png

td3=("twin critics=$S/watermaze-rdpg-skip-fb5-twin-seed1.checkpoints.csv"
  "twin critics + target policy smoothing 0.2=$W/watermaze-rdpg-skip-fb5-twin-tn02-seed1.checkpoints.csv"
  "twin critics + critic LSTM 128=$S/watermaze-rdpg-skip-fb5-twin-c128-seed1.checkpoints.csv"
  "DDPG=$W/watermaze-ddpg-seed0.checkpoints.csv")
plot "${td3[@]}" --metric attempt2-paired --out $o/attempt2-paired-td3.png
plot "${td3[@]}" --metric attempt3-paired --out $o/attempt3-paired-td3.png
plot "${td3[@]}" --metric return --out $o/return-td3.png

noise=("twin critics, OU sigma 0.3=$S/watermaze-rdpg-skip-fb5-twin-seed1.checkpoints.csv"
  "twin critics, OU sigma 0.3=$S/watermaze-rdpg-skip-fb5-twin-seed2.checkpoints.csv"
  "twin critics, OU sigma 0.15=$S/watermaze-rdpg-skip-fb5-twin-ou015-seed1.checkpoints.csv"
  "twin critics, OU sigma 0.15=$S/watermaze-rdpg-skip-fb5-twin-ou015-seed2.checkpoints.csv"
  "DDPG=$W/watermaze-ddpg-seed0.checkpoints.csv")
plot "${noise[@]}" --metric attempt2-paired --out $o/attempt2-paired-noise.png
plot "${noise[@]}" --metric attempt3-paired --out $o/attempt3-paired-noise.png
plot "${noise[@]}" --metric return --out $o/return-noise.png

twin=("RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed2.checkpoints.csv"
  "RDPG skip + forget_bias 5, seed 1=$S/watermaze-rdpg-skip-fb5-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 5 + twin critics=$S/watermaze-rdpg-skip-fb5-twin-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 5 + twin critics=$S/watermaze-rdpg-skip-fb5-twin-seed2.checkpoints.csv"
  "DDPG=$W/watermaze-ddpg-seed0.checkpoints.csv")
plot "${twin[@]}" --metric attempt2-paired --out $o/attempt2-paired-twin.png
plot "${twin[@]}" --metric attempt3-paired --out $o/attempt3-paired-twin.png
plot "${twin[@]}" --metric return --out $o/return-twin.png
plot "${twin[@]}" --metric success --out $o/success-twin.png

gates=("RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed2.checkpoints.csv"
  "RDPG skip + forget_bias 5, seed 1=$S/watermaze-rdpg-skip-fb5-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 5, seed 2=$S/watermaze-rdpg-skip-fb5-seed2.checkpoints.csv"
  "RDPG skip + chrono 200, seed 1=$S/watermaze-rdpg-skip-chrono200-seed1.checkpoints.csv"
  "DDPG=$W/watermaze-ddpg-seed0.checkpoints.csv")
plot "${gates[@]}" --metric attempt2-paired --out $o/attempt2-paired-gates.png
plot "${gates[@]}" --metric attempt3-paired --out $o/attempt3-paired-gates.png
plot "${gates[@]}" --metric success --out $o/success-gates.png

fb3=("RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed1.checkpoints.csv"
  "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed2.checkpoints.csv"
  "RSVG(0) skip + forget_bias 3, seed 1=$W/watermaze-rsvg0-skip-fb3-seed1.checkpoints.csv"
  "RSVG(0) skip + forget_bias 3, seed 2=$W/watermaze-rsvg0-skip-fb3-seed2.checkpoints.csv"
  "RDPG, rnn_lr_scale 0.3=$S/watermaze-rdpg-skip-fb3-rnnlr03-seed1.checkpoints.csv"
  "DDPG=$W/watermaze-ddpg-seed0.checkpoints.csv")
plot "${fb3[@]}" --metric attempt2-paired --out $o/attempt2-paired.png
plot "${fb3[@]}" --metric attempt3-paired --out $o/attempt3-paired.png

plot "RDPG skip + forget_bias 3=$S/watermaze-rdpg-skip-fb3-seed0.eval.csv" \
  "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed1.eval.csv" \
  "RDPG skip + forget_bias 3=$W/watermaze-rdpg-skip-fb3-seed2.eval.csv" \
  "RSVG(0) skip + forget_bias 3, seed 1=$W/watermaze-rsvg0-skip-fb3-seed1.eval.csv" \
  "RSVG(0) skip + forget_bias 3, seed 2=$W/watermaze-rsvg0-skip-fb3-seed2.eval.csv" \
  "DDPG=$W/watermaze-ddpg-seed0.eval.csv" --out $o/return-skip-fb3.png

seed0=(RDPG=$S/watermaze-rdpg-seed0.eval.csv RDPG-lr1e-3-u0.1=$S/watermaze-rdpg-lr1e-3-u01-seed0.eval.csv
  RDPG-skip=$S/watermaze-rdpg-skip-seed0.eval.csv RDPG-skip-fb3=$S/watermaze-rdpg-skip-fb3-seed0.eval.csv
  DDPG=$W/watermaze-ddpg-seed0.eval.csv)
plot "${seed0[@]}" --title "water maze: evaluation return (seed 0)" --out $o/return.png
plot "${seed0[@]}" --metric attempt2-ratio --title "water maze: attempt 2 / attempt 1, mean of per-episode ratios" \
  --out $o/attempt2-ratio.png
plot "${seed0[@]}" --metric attempt2-of-means --title "water maze: mean attempt 2 / mean attempt 1 steps" \
  --out $o/attempt2-of-means.png

plot "DDPG (both feed-forward)=$S/watermaze-full-ddpg-seed0.eval.csv" \
  "RDPG, both LSTM, lr 1e-3=$S/watermaze-full-rdpg-lr1e-3-seed0.eval.csv" \
  "RDPG, both LSTM, lr 3e-4=$S/watermaze-full-rdpg-seed0.eval.csv" \
  "RDPG, both LSTM, chrono 100, lr 3e-4=$S/watermaze-full-rdpg-chrono-seed0.eval.csv" \
  "RDPG, FF actor + LSTM critic, lr 3e-4=$S/watermaze-full-rdpg-ffactor-seed0.eval.csv" \
  "RDPG, LSTM actor + FF critic, lr 3e-4=$S/watermaze-full-rdpg-ffcritic-seed0.eval.csv" \
  --title "water maze with the platform visible: DDPG against RDPG" --out $o/full-observation.png

