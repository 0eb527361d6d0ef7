"""Gymnasium environments trained by the service: a learner whose config names only the episodes' shape
(``[episode]``), real hippo-replay and hippo-learner processes (hippo.service.LocalService), Python actors
as processes. The actors run the learner's evaluations; an environment of other sizes is refused before
it sends anything; a short training raises the return of an environment hippo never saw."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import hippo
from hippo.service import LocalService
from reach import Reach

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(os.environ.get("HIPPO_ACTOR_BIN", ROOT / "target" / "debug" / "hippo-actor")).parent

PENDULUM_P = textwrap.dedent(
    """
    [episode]
    name = "Pendulum-P"
    obs_dim = 2
    act_dim = 1
    horizon = 200
    [agent]
    algorithm = "rdpg"
    gamma = 0.9
    [agent.actor]
    hidden = 8
    obs_embed = 8
    act_embed = 4
    head = [16]
    [agent.critic]
    hidden = 8
    obs_embed = 8
    act_embed = 4
    head = [16]
    [run]
    batch_episodes = 4
    publish_every_updates = 5
    torch_threads = 1
    eval_every_env_steps = 600
    eval_episodes = 6
    """
)


REACH_DDPG = textwrap.dedent(
    """
    [episode]
    name = "Reach"
    obs_dim = 1
    act_dim = 1
    horizon = 20
    [agent]
    algorithm = "ddpg"
    gamma = 0.9
    actor_lr = 1e-3
    critic_lr = 1e-3
    [agent.actor]
    head = [32, 32]
    [agent.critic]
    head = [32, 32]
    [run]
    batch_episodes = 16
    publish_every_updates = 10
    torch_threads = 1
    eval_every_env_steps = 1000
    eval_episodes = 20
    """
)


def service(tmp_path: Path, config: str, **kw) -> LocalService:
    if not (BIN / "hippo-learner").exists():
        pytest.fail(f"{BIN}/hippo-learner is missing: build the binaries with `cargo build --workspace --bins`")
    path = tmp_path / "config.toml"
    path.write_text(config)
    return LocalService(path, tmp_path / "run", bin_dir=BIN, **kw)


def service_env(svc: LocalService) -> dict[str, str]:
    """The environment that points an actor process at the service."""
    return {**os.environ, "HIPPO_REPLAY_URL": svc.replay_url, "HIPPO_LEARNER_URL": svc.learner_url, "HIPPO_TOKEN": svc.token}


def actor_process(svc: LocalService, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "hippo.actor", "--warmup-episodes", "1", *args]
    return subprocess.Popen(cmd, env=service_env(svc), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen) -> str:
    """SIGTERM, as docker stop and LocalService send: the actor stops as on Ctrl-C."""
    proc.terminate()
    _, err = proc.communicate(timeout=60)
    return err


def test_python_actors_run_the_evaluations_of_a_learner_that_cannot_step_their_environment(tmp_path):
    with service(tmp_path, PENDULUM_P, samples_per_insert=0) as svc:
        actor = actor_process(svc, "--env", "Pendulum-v1", "--keep", "0,1")
        try:
            rows = svc.wait_for_evaluation(600, timeout=300)
        finally:
            err = stop(actor)
        assert actor.returncode in (0, 1, -signal.SIGINT, 130), err
        row = rows[0]
        assert row["episodes"] == 6 and row["env_steps"] >= 600, row
        # Pendulum-v1's reward lies in [-16.3, 0] per step: 200 steps of it.
        assert -16.3 * 200 <= row["return_mean"] <= 0, row

        # An environment of other sizes is refused before it sends anything.
        full = hippo.Actor(lambda: gym.make("Pendulum-v1"), max_episodes=1, evaluate=False, **svc.actor_args())
        with pytest.raises(RuntimeError, match="the learner trains episodes of 2 observation and 1 action values"):
            full.run()
    assert (tmp_path / "run" / "learner" / "learning_curve.png").exists()


def test_a_short_training_of_a_gymnasium_environment_raises_its_return(tmp_path):
    # Random actions on the evaluation seeds, for scale.
    env, rng = Reach(), np.random.default_rng(0)
    random_returns = []
    for i in range(20):
        env.reset(seed=hippo.EVAL_SEED_BASE + i)
        random_returns.append(sum(env.step(rng.uniform(-1, 1, 1))[1] for _ in range(20)))
    random_mean = float(np.mean(random_returns))
    # One update per environment step: 16 episodes of 20 steps sampled per episode inserted.
    with service(tmp_path, REACH_DDPG, samples_per_insert=320) as svc:
        actor = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("reach.py"))],
            env=service_env(svc),
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            rows = svc.wait_for_evaluation(4000, timeout=600)
        finally:
            err = stop(actor)
        assert actor.returncode in (0, 1, -signal.SIGINT, 130), err
    returns = [r["return_mean"] for r in rows]
    assert random_mean < -8, f"random actions score {random_mean:.2f}"
    assert returns[-1] > random_mean / 3, f"evaluations {returns}; random actions {random_mean:.2f}"
