"""hippo's tasks as Gymnasium environments.

Each of the seven tasks is registered twice under the ``hippo/`` namespace: the partially observed task of
the paper and its ``Full`` oracle variant, which also observes what the default hides (velocities, the
target, the platform...)::

    import gymnasium as gym
    import hippo  # registers the ids (or name the module in the id: gym.make("hippo:hippo/Pendulum-v0"))

    env = gym.make("hippo/Pendulum-v0")              # angle only, no velocity
    env = gym.make("hippo/PendulumFull-v0")          # angle and velocity
    env = gym.make("hippo/PixelReacher-v0", frame_size=48, render_mode="rgb_array")

Spaces: observations are float32 Boxes (frame pixels of the pixel tasks in [0, 1], every other feature
unbounded); actions are float32 Boxes in [-1, 1]. ``reset(seed=s)`` starts the episode that the Rust task's
seed ``s`` names, so a Gymnasium episode and a hippo actor's episode of the same seed and actions are the
same, value for value. ``reset()`` without a seed draws the next seed from the environment's ``np_random``.
No task has a terminal state: every episode ends ``truncated`` at the task's horizon T.

``info`` carries ``"event"`` on steps where the water maze reports one (``"goal_reached"``, ``"relocated"``)
and, at the last step of tasks with a success rule (reacher, gripper and their pixel and full variants),
``"is_success"``.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hippo._hippo import Task

#: Gymnasium names of hippo's tasks: task name -> the CamelCase name used in ids.
TASKS: dict[str, str] = {
    "pendulum": "Pendulum",
    "cartpole": "Cartpole",
    "reacher": "Reacher",
    "gripper": "Gripper",
    "watermaze": "WaterMaze",
    "pixel-pendulum": "PixelPendulum",
    "pixel-reacher": "PixelReacher",
}

#: Every registered id, partially observed and full variants: "hippo/Pendulum-v0", "hippo/PendulumFull-v0", ...
ENV_IDS: list[str] = [f"hippo/{camel}{suffix}-v0" for camel in TASKS.values() for suffix in ("", "Full")]


def observation_space(spec: dict[str, Any]) -> spaces.Box:
    """The Box of a task's observations: [0, 1] for frame pixels, unbounded for every other feature."""
    low = np.full(spec["obs_dim"], -np.inf, dtype=np.float32)
    high = np.full(spec["obs_dim"], np.inf, dtype=np.float32)
    if spec["frame"] is not None:
        height, width = spec["frame"]
        low[: height * width] = 0.0
        high[: height * width] = 1.0
    return spaces.Box(low, high, dtype=np.float32)


def action_space(spec: dict[str, Any]) -> spaces.Box:
    """The Box of a task's actions: [-1, 1] in every dimension."""
    return spaces.Box(-1.0, 1.0, shape=(spec["act_dim"],), dtype=np.float32)


def _seed_of(seed: int) -> int:
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or not 0 <= int(seed) < 2**64:
        raise ValueError(f"seed must be an integer in [0, 2**64), got {seed!r}")
    return int(seed)


class HippoEnv(gym.Env[np.ndarray, np.ndarray]):
    """One of hippo's tasks as a ``gymnasium.Env``.

    Args:
        task: a task name (``hippo.task_names()``: pendulum, cartpole, reacher, gripper, watermaze,
            pixel-pendulum, pixel-reacher).
        full: the oracle variant that also observes the hidden state.
        frame_size: side of the pixel tasks' square frame (8 to 256; ignored by the others).
        render_mode: None or "rgb_array" (every task but the water maze draws itself).
        render_size: side of the rendered image in pixels.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str,
        full: bool = False,
        frame_size: int = 32,
        render_mode: str | None = None,
        render_size: int = 256,
    ) -> None:
        self._task = Task(task, full, frame_size)
        spec = self._task.spec
        self.task_spec: dict[str, Any] = spec
        self.horizon: int = spec["horizon"]
        self.observation_space = observation_space(spec)
        self.action_space = action_space(spec)
        # The water maze has no picture of a single moment (its pictures are whole trajectories).
        modes = [] if spec["name"] == "watermaze" else ["rgb_array"]
        self.metadata = {"render_modes": modes, "render_fps": max(1, round(1.0 / spec["control_dt"]))}
        if render_mode is not None and render_mode not in modes:
            raise ValueError(f"{spec['name']}: render_mode {render_mode!r} is not one of {modes}")
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self._ready = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts an episode: the one of ``seed``, or one whose seed ``np_random`` draws."""
        if seed is not None:
            _seed_of(seed)
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**63))
        obs = self._task.reset(episode_seed)
        self._ready = True
        return obs, {"seed": episode_seed}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Applies ``action`` (act_dim values in [-1, 1]; finite values outside are clipped)."""
        action = np.ascontiguousarray(action, dtype=np.float32).reshape(-1)
        obs, reward, terminated, truncated, event = self._task.step(action)
        info: dict[str, Any] = {}
        if event is not None:
            info["event"] = event
        if terminated or truncated:
            success = self._task.success()
            if success is not None:
                info["is_success"] = success
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """An RGB image of the present state when render_mode is "rgb_array", else None."""
        if self.render_mode != "rgb_array":
            return None
        return self._task.render(self.render_size)

    def success(self) -> bool | None:
        """Whether the episode so far meets the task's success rule; None for tasks judged by return."""
        return self._task.success()




def register_envs() -> None:
    """Registers every id of ``ENV_IDS`` with Gymnasium (done on ``import hippo``; safe to call again)."""
    for task, camel in TASKS.items():
        for full, suffix in ((False, ""), (True, "Full")):
            env_id = f"hippo/{camel}{suffix}-v0"
            if env_id in gym.registry:
                continue
            gym.register(
                id=env_id,
                entry_point="hippo.envs:HippoEnv",
                kwargs={"task": task, "full": full},
                # The task truncates every episode at its horizon itself.
                max_episode_steps=None,
                disable_env_checker=False,
            )
