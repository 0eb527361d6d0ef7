"""Trains a Gymnasium environment with hippo's service: replay and the learner as processes
(hippo.service.LocalService), Python actors (`python -m hippo.actor`) as processes beside them, until the
learner records an evaluation at --steps environment steps; then a test evaluation of the final policy on
the held-out test seeds (hippo.torch.evaluate, seeds hippo.TEST_SEED_BASE + i).

    ./hippo python scripts/gym_train.py --env Pendulum-v1 --keep 0,1 \\
        --config configs/gym/pendulum-p-rdpg.toml --seed 1 --steps 50000 --run-dir runs/gym/pendulum-p-rdpg-seed1

The run folder gets replay/, learner/ (checkpoints, eval.csv, TensorBoard events), the processes' logs,
times.csv (each evaluation with the wall-clock seconds since the service started, as this script saw it
appear) and test.csv (the test episodes). The summary line on stdout is JSON. The binaries come from
target/release (`cargo build --release -p replay -p learner`; --bin-dir names another folder).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym

import hippo
import hippo.torch
from hippo.service import LocalService

ROOT = Path(__file__).resolve().parents[1]


def make_env_factory(env_id: str, keep: list[int] | None):
    def make_env() -> gym.Env:
        env = gym.make(env_id)
        return hippo.KeepObservation(env, keep) if keep else env

    return make_env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", required=True, help="a Gymnasium id, e.g. Pendulum-v1")
    ap.add_argument("--keep", help="observation indices the agent sees, e.g. 0,1 (hippo.KeepObservation)")
    ap.add_argument("--config", required=True, help="the learner's config, with an [episode] shape")
    ap.add_argument("--seed", type=int, default=0, help="run.seed of the learner and the actors' seed")
    ap.add_argument("--steps", type=int, default=50_000, help="environment steps to train for")
    ap.add_argument("--run-dir", required=True, help="a new folder for the run")
    ap.add_argument("--actors", type=int, default=1, help="actor processes")
    ap.add_argument("--samples-per-insert", type=float, default=800.0, help="replay's rate limiter")
    ap.add_argument("--insert-unit", choices=["episodes", "steps"], default="episodes",
                    help="what the limiter counts as one insert (steps: for episodes that terminate)")
    ap.add_argument("--test-episodes", type=int, default=100)
    ap.add_argument("--torch-threads", type=int, default=1, help="the learner's libtorch threads (run.torch_threads)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a field of the learner's config, e.g. agent.critic_lr=1e-4 (repeatable)")
    ap.add_argument("--bin-dir", default=str(ROOT / "target" / "release"))
    ap.add_argument("--timeout", type=float, default=7200.0, help="seconds the training may take")
    args = ap.parse_args()

    run_dir = Path(args.run_dir)
    if (run_dir / "learner" / "eval.csv").exists():
        sys.exit(f"gym_train: {run_dir} holds a run already; give a new --run-dir")
    keep = [int(i) for i in args.keep.split(",")] if args.keep else None
    make_env = make_env_factory(args.env, keep)
    service = LocalService(
        args.config,
        run_dir,
        overrides=[f"run.seed={args.seed}", *args.set],
        samples_per_insert=args.samples_per_insert,
        insert_unit=args.insert_unit,
        bin_dir=args.bin_dir,
        torch_threads=args.torch_threads,
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    times = open(run_dir / "times.csv", "w", newline="")
    writer = csv.writer(times)
    writer.writerow(["env_steps", "updates", "seconds", "return_mean", "return_std"])

    def seen(row: dict, seconds: float) -> None:
        writer.writerow([int(row["env_steps"]), int(row["updates"]), f"{seconds:.1f}", row["return_mean"], row["return_std"]])
        times.flush()
        print(f"{seconds:7.1f} s  {int(row['env_steps']):>7} steps  return {row['return_mean']:8.1f}", flush=True)

    actors = []
    with service:
        env = {
            **os.environ,
            "HIPPO_REPLAY_URL": service.replay_url,
            "HIPPO_LEARNER_URL": service.learner_url,
            "HIPPO_TOKEN": service.token,
        }
        for k in range(args.actors):
            cmd = [sys.executable, "-m", "hippo.actor", "--env", args.env, "--seed", str(args.seed * 1000 + k)]
            if args.keep:
                cmd += ["--keep", args.keep]
            log = open(run_dir / f"actor-{k}.log", "w")
            actors.append(subprocess.Popen(cmd, env=env, stdout=log, stderr=log))
        try:
            rows = service.wait_for_evaluation(args.steps, timeout=args.timeout, on_new=seen)
        finally:
            for a in actors:
                a.terminate()
            for a in actors:
                try:
                    a.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    a.kill()
        train_seconds = time.monotonic() - service.started_at
    times.close()

    policy = hippo.torch.load_policy(run_dir / "learner")
    episodes = hippo.torch.evaluate(policy, make_env, episodes=args.test_episodes)
    with open(run_dir / "test.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["seed", "steps", "return", "terminated", "success"])
        w.writeheader()
        w.writerows(episodes)
    returns = [e["return"] for e in episodes]
    mean = sum(returns) / len(returns)
    summary = {
        "env": args.env,
        "keep": keep,
        "config": args.config,
        "seed": args.seed,
        "env_steps": int(rows[-1]["env_steps"]),
        "updates": int(rows[-1]["updates"]),
        "train_seconds": round(train_seconds, 1),
        "last_eval_return": rows[-1]["return_mean"],
        "test_return_mean": mean,
        "test_episodes": len(returns),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
