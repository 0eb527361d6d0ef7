"""hippo's tasks as Gymnasium environments: the checker, parity with the Rust actor, batching, bad input."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hippo

ROOT = Path(__file__).resolve().parents[2]
ACTOR_BIN = Path(os.environ.get("HIPPO_ACTOR_BIN", ROOT / "target" / "debug" / "hippo-actor"))

VARIANTS = [(task, full) for task in hippo.envs.TASKS for full in (False, True)]


def env_id(task: str, full: bool) -> str:
    return f"hippo/{hippo.envs.TASKS[task]}{'Full' if full else ''}-v0"


def test_every_task_and_variant_is_registered():
    assert sorted(hippo.task_names()) == sorted(hippo.envs.TASKS)
    assert len(hippo.ENV_IDS) == 14
    for task, full in VARIANTS:
        assert env_id(task, full) in gym.registry
    assert "hippo/WaterMaze-v0" in hippo.ENV_IDS


@pytest.mark.parametrize("task,full", VARIANTS)
def test_gymnasium_env_checker_passes(task, full):
    render_mode = None if task == "watermaze" else "rgb_array"
    env = gym.make(env_id(task, full), render_mode=render_mode, render_size=64)
    check_env(env.unwrapped, skip_render_check=render_mode is None)
    spec = env.unwrapped.task_spec
    assert env.observation_space.shape == (spec["obs_dim"],)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.shape == (spec["act_dim"],)
    assert (env.action_space.low == -1).all() and (env.action_space.high == 1).all()


def rust_trace(task: str, full: bool, seed: int, action_seed: int) -> list[dict]:
    if not ACTOR_BIN.exists():
        pytest.fail(f"{ACTOR_BIN} is missing: build it with `cargo build -p actor --bin hippo-actor`")
    cmd = [str(ACTOR_BIN), "trace", "--task", task, "--seed", str(seed), "--action-seed", str(action_seed)]
    if full:
        cmd.append("--full")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return [json.loads(line) for line in out.splitlines()]


@pytest.mark.parametrize("task,full", VARIANTS)
def test_observations_equal_the_rust_actors_for_the_same_seed_and_actions(task, full):
    seed, action_seed = 7, 11
    trace = rust_trace(task, full, seed, action_seed)
    env = gym.make(env_id(task, full))
    obs, _ = env.reset(seed=seed)
    np.testing.assert_array_equal(obs, np.asarray(trace[0]["obs"], dtype=np.float32))
    for t, step in enumerate(trace[1:], start=1):
        obs, reward, terminated, truncated, _ = env.step(np.asarray(step["action"], dtype=np.float32))
        np.testing.assert_array_equal(obs, np.asarray(step["obs"], dtype=np.float32), err_msg=f"step {t}")
        assert np.float32(reward) == np.float32(step["reward"]), f"step {t}"
        assert (terminated, truncated) == (step["terminated"], step["truncated"]), f"step {t}"
    assert truncated and len(trace) - 1 == env.unwrapped.horizon


def test_the_same_seed_gives_the_same_episode_and_another_seed_another():
    env = gym.make("hippo/Reacher-v0")
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a is not b, "every reset returns a fresh array"


def test_success_is_reported_at_the_last_step():
    env = gym.make("hippo/Reacher-v0")
    env.reset(seed=0)
    info = {}
    truncated = False
    while not truncated:
        _, _, _, truncated, info = env.step(env.action_space.sample())
    assert isinstance(info["is_success"], bool)


def test_render_draws_the_scene_and_the_pixel_frame():
    env = gym.make("hippo/Reacher-v0", render_mode="rgb_array", render_size=96)
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (96, 96, 3) and image.dtype == np.uint8
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 2, "the arm and the target are drawn"
    pixel = gym.make("hippo/PixelPendulum-v0", render_mode="rgb_array", render_size=64)
    obs, _ = pixel.reset(seed=0)
    frame = pixel.render()
    assert frame.shape == (64, 64, 3)
    np.testing.assert_array_equal(frame[::2, ::2, 0], np.round(obs[: 32 * 32].reshape(32, 32) * 255).astype(np.uint8))
    with pytest.raises(ValueError, match="render_mode"):
        gym.make("hippo/WaterMaze-v0", render_mode="rgb_array")


def test_bad_input_is_refused_with_a_message_that_names_it():
    env = gym.make("hippo/Cartpole-v0").unwrapped
    with pytest.raises(ValueError, match="before reset"):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action has 2 values, expected 1"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match=r"action\[0\] = NaN is not finite"):
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match="seed must be an integer"):
        env.reset(seed=-1)
    with pytest.raises(ValueError, match="unknown task \"pendulm\""):
        hippo.HippoEnv("pendulm")
    with pytest.raises(ValueError, match="frame_size = 4"):
        hippo.HippoEnv("pixel-reacher", frame_size=4)


def test_the_vector_env_steps_the_same_episodes_as_single_envs():
    n, seed = 3, 5
    vec = hippo.HippoVectorEnv("pendulum", n)
    singles = [gym.make("hippo/Pendulum-v0") for _ in range(n)]
    obs, _ = vec.reset(seed=seed)
    for i, env in enumerate(singles):
        o, _ = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], o)
    rng = np.random.default_rng(0)
    horizon = singles[0].unwrapped.horizon
    for t in range(horizon):
        actions = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
        obs, rewards, terminated, truncated, info = vec.step(actions)
        for i, env in enumerate(singles):
            o, r, _, tr, _ = env.step(actions[i])
            assert np.float32(r) == rewards[i]
            assert tr == truncated[i]
            if tr:
                np.testing.assert_array_equal(info["final_obs"][i], o)
            else:
                np.testing.assert_array_equal(obs[i], o)
    assert truncated.all() and info["_final_obs"].all()
    # The next episodes started in the same call, from each instance's own seed stream.
    again = hippo.HippoVectorEnv("pendulum", n)
    again.reset(seed=seed)
    for _ in range(horizon):
        o2, *_ = again.step(np.zeros((n, 1), np.float32))
    vec.reset(seed=seed)
    for _ in range(horizon):
        o1, *_ = vec.step(np.zeros((n, 1), np.float32))
    np.testing.assert_array_equal(o1, o2)
    with pytest.raises(ValueError, match=r"actions have shape \[3, 2\], expected \[3, 1\]"):
        vec._batch.step(np.zeros((3, 2), np.float32))


def test_keep_observation_hides_features_of_any_box_env():
    env = hippo.KeepObservation(gym.make("Pendulum-v1"), [0, 1])
    assert env.observation_space.shape == (2,)
    obs, _ = env.reset(seed=0)
    full, _ = gym.make("Pendulum-v1").reset(seed=0)
    np.testing.assert_array_equal(obs, full[:2])
    check_env(hippo.KeepObservation(gym.make("Pendulum-v1").unwrapped, [2]), skip_render_check=True)
    with pytest.raises(ValueError, match="outside the observation"):
        hippo.KeepObservation(gym.make("Pendulum-v1"), [3])
    with pytest.raises(TypeError, match="Box"):
        hippo.KeepObservation(gym.make("FrozenLake-v1"), [0])
