"""Type stubs of hippo's Rust core (``hippo._hippo``)."""

from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str
EVAL_SEED_BASE: int
"""Seeds ``EVAL_SEED_BASE + i`` are the evaluations' during training (the learner hands them to actors)."""
TEST_SEED_BASE: int
"""Seeds ``TEST_SEED_BASE + i`` are the held-out test set, read only by final evaluations."""

def task_names() -> list[str]:
    """The names of hippo's tasks: pendulum, cartpole, reacher, gripper, watermaze, pixel-pendulum, pixel-reacher."""

class Task:
    """One of hippo's tasks, stepped in Rust. Errors are ValueErrors that name what was wrong."""

    def __init__(self, name: str, full: bool = False, frame_size: int = 32) -> None: ...
    @property
    def spec(self) -> dict[str, Any]:
        """name, full, obs_dim, act_dim, horizon, control_dt, frame ((height, width) or None)."""
    def reset(self, seed: int) -> npt.NDArray[np.float32]:
        """Starts the episode of ``seed`` and returns its first observation."""
    def step(
        self, action: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, str | None]:
        """(observation, reward, terminated, truncated, event) after ``action``."""
    def success(self) -> bool | None:
        """The task's success rule on the episode so far; None for tasks judged by return."""
    def render(self, size: int) -> npt.NDArray[np.uint8] | None:
        """A (size, size, 3) RGB image of the present state; None for the water maze."""

class TaskBatch:
    """``n`` instances of one task, stepped in one call with the GIL released (same-step autoreset)."""

    def __init__(self, name: str, n: int, full: bool = False, frame_size: int = 32) -> None: ...
    @property
    def spec(self) -> dict[str, Any]: ...
    @property
    def n(self) -> int: ...
    def reset(self, seeds: list[int]) -> npt.NDArray[np.float32]:
        """Starts instance i on seeds[i]; returns observations of shape (n, obs_dim)."""
    def step(
        self, actions: npt.NDArray[np.float32]
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        dict[str, dict[int, Any]],
    ]:
        """(observations, rewards, terminated, truncated, {"obs": {i: last obs}, "success": {i: bool | None}})."""

def run_actor(
    adapters: list[Any],
    obs_dim: int,
    act_dim: int,
    horizon: int,
    label: str,
    config_json: str,
    evaluator: Any | None = None,
) -> dict[str, int]:
    """The actor process's loop on environment adapters (``hippo.actor.Actor.run`` calls it); with an
    ``evaluator`` adapter it also runs its share of the learner's evaluations on it."""
