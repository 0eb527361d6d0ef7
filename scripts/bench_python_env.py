"""Steps per second of hippo's tasks from Python: HippoVectorEnv (N instances stepped by one Rust call, GIL
released) against gymnasium.vector.SyncVectorEnv over the same task's HippoEnv (one Python call per
instance), both with same-step autoreset and the same random actions, on one thread.

Run: ./hippo python scripts/bench_python_env.py [--tasks pendulum,reacher] [--envs 1,16,64] [--seconds 2]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np

import hippo


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}, gymnasium {gym.__version__}"


def rate(env, n: int, seconds: float) -> float:
    """Environment steps per second (instances × calls) over about `seconds`, after a warm-up."""
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(64, *env.action_space.shape)).astype(np.float32)
    for i in range(20):
        env.step(actions[i % 64])
    calls, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        for i in range(50):
            env.step(actions[i % 64])
        calls += 50
    return calls * n / elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="pendulum,cartpole,reacher,gripper,watermaze,pixel-pendulum")
    ap.add_argument("--envs", default="1,16,64")
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args()
    print(f"machine: {machine()}")
    print(f"{'task':<16} {'envs':>5} {'SyncVectorEnv steps/s':>22} {'HippoVectorEnv steps/s':>23} {'ratio':>7}")
    for task in args.tasks.split(","):
        for n in (int(x) for x in args.envs.split(",")):
            sync = gym.vector.SyncVectorEnv(
                [lambda: hippo.HippoEnv(task) for _ in range(n)],
                autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
            )
            batched = hippo.HippoVectorEnv(task, n)
            s, b = rate(sync, n, args.seconds), rate(batched, n, args.seconds)
            print(f"{task:<16} {n:>5} {s:>22.0f} {b:>23.0f} {b / s:>6.2f}x", flush=True)


if __name__ == "__main__":
    main()
