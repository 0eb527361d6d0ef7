"""Stable-Baselines3 beside hippo on Gymnasium's pendulum, with the RL Zoo's hyperparameters (rl_zoo3 2.9.2,
hyperparams/ppo_lstm.yml and td3.yml):

- ``recurrent-ppo``: sb3-contrib's RecurrentPPO on the masked pendulum (hippo.KeepObservation(Pendulum-v1,
  [0, 1]): cos θ, sin θ, the Zoo's PendulumNoVel-v1), 100 k steps;
- ``td3``: SB3's TD3 on the fully observed Pendulum-v1, 20 k steps.

Every --eval-every environment steps the training clock stops and the deterministic policy runs
--eval-episodes greedy episodes on the evaluation seeds hippo's learner hands its actors
(hippo.EVAL_SEED_BASE + i), so the seconds in the CSV are training time only; at the end it runs the
test seeds (hippo.TEST_SEED_BASE + i). It writes <out>/times.csv (env_steps, seconds, return_mean,
return_std), <out>/eval.csv (the same evaluations in hippo's eval.csv layout, for `hippo plot`) and
<out>/summary.json, and prints the summary.

    pip install -r scripts/requirements-sb3.txt      # into a Python with the hippo package
    python scripts/sb3_pendulum.py recurrent-ppo --seed 1 --out runs/sb3/recurrent-ppo-seed1
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import VecNormalize
from sb3_contrib import RecurrentPPO

import hippo


def masked() -> gym.Env:
    return hippo.KeepObservation(gym.make("Pendulum-v1"), [0, 1])


def full() -> gym.Env:
    return gym.make("Pendulum-v1")


def build(algo: str, seed: int):
    """The model and its training VecEnv, as the Zoo's hyperparameters give them."""
    if algo == "recurrent-ppo":
        # PendulumNoVel-v1: normalize: True, n_envs: 4, n_timesteps: 1e5, n_steps: 1024, gae_lambda: 0.95,
        # gamma: 0.9, n_epochs: 10, ent_coef: 0.0, learning_rate: 1e-3, clip_range: 0.2, use_sde: True,
        # sde_sample_freq: 4, policy_kwargs: ortho_init=False, ReLU, lstm_hidden_size=64,
        # enable_critic_lstm=True, net_arch=dict(pi=[64], vf=[64]).
        venv = VecNormalize(make_vec_env(masked, n_envs=4, seed=seed))
        model = RecurrentPPO(
            "MlpLstmPolicy",
            venv,
            n_steps=1024,
            gae_lambda=0.95,
            gamma=0.9,
            n_epochs=10,
            ent_coef=0.0,
            learning_rate=1e-3,
            clip_range=0.2,
            use_sde=True,
            sde_sample_freq=4,
            policy_kwargs=dict(
                ortho_init=False,
                activation_fn=torch.nn.ReLU,
                lstm_hidden_size=64,
                enable_critic_lstm=True,
                net_arch=dict(pi=[64], vf=[64]),
            ),
            seed=seed,
            device="cpu",
        )
        return model, venv, 100_000, masked
    if algo == "td3":
        # Pendulum-v1: n_timesteps: 20000, gamma: 0.98, buffer_size: 200000, learning_starts: 10000,
        # noise_type: normal, noise_std: 0.1, gradient_steps: 1, train_freq: 1, learning_rate: 1e-3,
        # policy_kwargs: net_arch=[400, 300].
        venv = make_vec_env(full, n_envs=1, seed=seed)
        model = TD3(
            "MlpPolicy",
            venv,
            gamma=0.98,
            buffer_size=200_000,
            learning_starts=10_000,
            action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)),
            gradient_steps=1,
            train_freq=1,
            learning_rate=1e-3,
            policy_kwargs=dict(net_arch=[400, 300]),
            seed=seed,
            device="cpu",
        )
        return model, venv, 20_000, full
    raise SystemExit(f"unknown algorithm {algo}: recurrent-ppo or td3")


def evaluate(model, venv, make_env, episodes: int, seed_base: int) -> list[float]:
    """Greedy episodes, ten side by side, each reset with its own seed; observations normalised with the
    training statistics (frozen) where the model trains on VecNormalize's."""
    returns: list[float] = []
    recurrent = isinstance(model, RecurrentPPO)
    for start in range(0, episodes, 10):
        envs = [make_env() for _ in range(min(10, episodes - start))]
        obs = np.stack([e.reset(seed=seed_base + start + k)[0] for k, e in enumerate(envs)])
        total, state, starts = np.zeros(len(envs)), None, np.ones(len(envs), dtype=bool)
        for _ in range(200):
            o = venv.normalize_obs(obs) if isinstance(venv, VecNormalize) else obs
            if recurrent:
                action, state = model.predict(o, state=state, episode_start=starts, deterministic=True)
                starts = np.zeros(len(envs), dtype=bool)
            else:
                action, _ = model.predict(o, deterministic=True)
            for k, e in enumerate(envs):
                obs[k], r, _, _, _ = e.step(action[k])
                total[k] += r
        returns += total.tolist()
    return returns


# learner::eval::CSV_HEADER: hippo's eval.csv columns.
HIPPO_EVAL_HEADER = (
    "env_steps,updates,policy_version,episodes,return_mean,return_std,success_rate,attempt1,attempt2,attempt3,"
    "ratio2,ratio3,reached1,reached2,reached3,paired2,paired3"
).split(",")


class Evaluations(BaseCallback):
    """Evaluates every `every` steps, the training clock stopped meanwhile."""

    def __init__(self, every: int, episodes: int, make_env, venv, out: Path) -> None:
        super().__init__()
        self.every, self.episodes, self.make_env, self.venv = every, episodes, make_env, venv
        self.next, self.train_seconds, self.last = every, 0.0, time.monotonic()
        # times.csv: the evaluations with the training seconds; eval.csv: the same in hippo's eval.csv
        # layout, which `hippo plot` draws beside hippo's runs.
        self.file = open(out / "times.csv", "w", newline="")
        self.csv = csv.writer(self.file)
        self.csv.writerow(["env_steps", "seconds", "return_mean", "return_std"])
        self.hippo_file = open(out / "eval.csv", "w", newline="")
        self.hippo_csv = csv.writer(self.hippo_file)
        self.hippo_csv.writerow(HIPPO_EVAL_HEADER)
        self.rows: list[tuple[int, float, float]] = []

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next:
            self.train_seconds += time.monotonic() - self.last
            r = evaluate(self.model, self.venv, self.make_env, self.episodes, hippo.EVAL_SEED_BASE)
            self.csv.writerow([self.num_timesteps, f"{self.train_seconds:.1f}", np.mean(r), np.std(r)])
            self.file.flush()
            row = [self.num_timesteps, 0, 0, len(r), np.mean(r), np.std(r)]
            self.hippo_csv.writerow(row + [""] * (len(HIPPO_EVAL_HEADER) - len(row)))
            self.hippo_file.flush()
            self.rows.append((self.num_timesteps, self.train_seconds, float(np.mean(r))))
            print(f"{self.train_seconds:7.1f} s  {self.num_timesteps:>7} steps  return {np.mean(r):8.1f}", flush=True)
            while self.next <= self.num_timesteps:
                self.next += self.every
            self.last = time.monotonic()
        return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("algo", choices=["recurrent-ppo", "td3"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", required=True)
    ap.add_argument("--eval-every", type=int, default=2500)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--bar", type=float, default=-200.0)
    ap.add_argument("--steps", type=int, default=0, help="environment steps (default: the Zoo's n_timesteps)")
    ap.add_argument(
        "--threads", type=int, default=os.cpu_count() or 1, help="torch threads (default: every core, as many as hippo's processes use)"
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=False)
    model, venv, steps, make_env = build(args.algo, args.seed)
    steps = args.steps or steps
    cb = Evaluations(args.eval_every, args.eval_episodes, make_env, venv, out)
    model.learn(total_timesteps=steps, callback=cb)
    test = evaluate(model, venv, make_env, args.eval_episodes, hippo.TEST_SEED_BASE)
    first = next(((s, t) for s, t, r in cb.rows if r >= args.bar), None)
    summary = {
        "algo": args.algo,
        "seed": args.seed,
        "env_steps": steps,
        "train_seconds": round(cb.train_seconds, 1),
        "first_bar_steps": first[0] if first else None,
        "first_bar_seconds": round(first[1], 1) if first else None,
        "last_eval_return": cb.rows[-1][2] if cb.rows else None,
        "test_return_mean": float(np.mean(test)),
        "torch_threads": args.threads,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
