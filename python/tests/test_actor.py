"""hippo.Actor: a Gymnasium environment's episodes reach a real replay server; bad input stores nothing."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import hippo

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(os.environ.get("HIPPO_ACTOR_BIN", ROOT / "target" / "debug" / "hippo-actor")).parent
TOKEN = "python-actor-test-token-0123456789"


@pytest.fixture
def replay(tmp_path):
    """A hippo-replay process on a free loopback port; yields (url, data_dir)."""
    exe = BIN / "hippo-replay"
    if not exe.exists():
        pytest.fail(f"{exe} is missing: build it with `cargo build -p replay --bin hippo-replay`")
    data = tmp_path / "replay-data"
    proc = subprocess.Popen(
        [str(exe), "--listen", "127.0.0.1:0", "--data-dir", str(data), "--token", TOKEN, "--no-ipc"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("listening on "), line
        yield f"http://{line.split()[-1]}", data
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def audit(data: Path, acks: Path) -> dict:
    out = subprocess.run(
        [str(BIN / "hippo-replay"), "audit", "--data-dir", str(data), "--acks", str(acks), "--json"],
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout)


class Terminating(gym.Env):
    """Box spaces, actions bounded to [0, 2], a terminal state after `length` steps; records its actions."""

    def __init__(self, length: int = 7, nan_at: int | None = None) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(0.0, 2.0, shape=(1,), dtype=np.float32)
        self.length, self.nan_at, self.t = length, nan_at, 0
        self.actions: list[float] = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        self.actions.append(float(action[0]))
        obs = np.array([self.t, float(action[0])], np.float32)
        if self.nan_at is not None and self.t == self.nan_at:
            obs[1] = np.nan
        return obs, -float(action[0]), self.t >= self.length, False, {}


def test_a_python_actors_episodes_reach_replay_and_are_acknowledged(replay, tmp_path):
    url, data = replay
    acks = tmp_path / "acks.log"
    actor = hippo.Actor(
        lambda: hippo.KeepObservation(gym.make("Pendulum-v1"), [0, 1]),
        replay=url,
        token=TOKEN,
        max_episodes=3,
        ack_log=acks,
    )
    assert (actor.obs_dim, actor.act_dim, actor.horizon) == (2, 1, 200)
    stats = actor.run()
    assert stats["acked"] == 3 and stats["steps"] >= 3 * 200, stats
    report = audit(data, acks)
    assert report["acknowledged"] == 3 and report["logged_episodes"] == 3, report
    assert report["lost"] == [] and report["duplicates"] == [], report


def test_terminal_steps_end_episodes_and_actions_are_mapped_onto_the_bounds(replay, tmp_path):
    url, data = replay
    env = Terminating(length=7)
    actor = hippo.Actor(lambda: env, replay=url, token=TOKEN, max_episodes=4, max_episode_steps=20)
    stats = actor.run()
    assert stats["acked"] == 4
    assert stats["steps"] == 7 * stats["episodes"], "each episode ends at its terminal step, not the horizon"
    a = np.array(env.actions)
    assert ((0.0 <= a) & (a <= 2.0)).all() and (a > 1.0).any() and (a < 1.0).any(), a


def test_a_hippo_task_brings_its_own_horizon():
    # hippo's ids register no max_episode_steps (each task truncates at its horizon itself): the actor
    # takes the task's, as the compose stack's Python actor of hippo/Pendulum-v0 does.
    for env_id, task in [("hippo/Pendulum-v0", "pendulum"), ("hippo/WaterMaze-v0", "watermaze")]:
        actor = hippo.Actor(lambda: gym.make(env_id), replay="http://127.0.0.1:9", token=TOKEN)
        assert actor.horizon == hippo.Task(task).spec["horizon"], env_id


def test_bad_environments_and_a_wrong_token_are_refused_and_store_nothing(replay, tmp_path):
    url, data = replay
    with pytest.raises(TypeError, match="Box action space"):
        hippo.Actor(lambda: gym.make("CartPole-v1"), replay=url, token=TOKEN)
    with pytest.raises(ValueError, match="max_episode_steps"):
        hippo.Actor(lambda: Terminating(), replay=url, token=TOKEN)
    acks = tmp_path / "acks.log"
    actor = hippo.Actor(
        lambda: Terminating(nan_at=3), replay=url, token=TOKEN, max_episodes=2, max_episode_steps=20, ack_log=acks
    )
    with pytest.raises(RuntimeError, match=r"observation\[1\] = NaN is not finite"):
        actor.run()
    wrong = hippo.Actor(lambda: Terminating(), replay=url, token="x" * 34, max_episodes=1, max_episode_steps=20)
    with pytest.raises(RuntimeError, match="token"):
        wrong.run()
    acks.touch()
    assert audit(data, acks)["logged_episodes"] == 0
