"""N instances of one hippo task as a ``gymnasium.vector.VectorEnv``, stepped in Rust with the GIL released."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hippo._hippo import TaskBatch
from hippo.envs import _seed_of, action_space, observation_space


class HippoVectorEnv(VectorEnv):
    """``num_envs`` instances of one task, stepped together by one Rust call.

    It behaves as ``gymnasium.vector.SyncVectorEnv`` over ``HippoEnv`` with
    ``autoreset_mode=AutoresetMode.SAME_STEP``: an instance whose episode ends in ``step`` is reset in the
    same call; the observation returned for it is the next episode's first, and
    ``info["final_obs"][i]`` (with the mask ``info["_final_obs"]``) holds the episode's last one.
    ``info["final_info"]["is_success"]`` carries the ended episodes' success where the task has a rule.

    Seeds: ``reset(seed=s)`` starts instance i on seed ``s + i`` (as SyncVectorEnv does); each instance
    draws the seeds of its later episodes from its own stream, so the same reset repeats every episode.

    Args:
        task: a task name (``hippo.task_names()``).
        num_envs: the number of instances.
        full: the oracle variant.
        frame_size: side of the pixel tasks' frame.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, task: str, num_envs: int, full: bool = False, frame_size: int = 32) -> None:
        self._batch = TaskBatch(task, int(num_envs), full, frame_size)
        spec = self._batch.spec
        self.task_spec: dict[str, Any] = spec
        self.num_envs = int(num_envs)
        self.single_observation_space = observation_space(spec)
        self.single_action_space = action_space(spec)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self.autoreset_mode = AutoresetMode.SAME_STEP

    def reset(
        self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts every instance: on ``seed + i``, on ``seed[i]`` for a list, or on seeds ``np_random`` draws."""
        if seed is None:
            if not hasattr(self, "_np_random") or self._np_random is None:
                self._np_random, _ = seeding.np_random(None)
            seeds = [int(s) for s in self._np_random.integers(0, 2**63, size=self.num_envs)]
        elif isinstance(seed, (int, np.integer)):
            self._np_random, _ = seeding.np_random(int(seed))
            seeds = [_seed_of(int(seed) + i) for i in range(self.num_envs)]
        else:
            seeds = [_seed_of(s) for s in seed]
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset got {len(seeds)} seeds for {self.num_envs} environments")
        return self._batch.reset(seeds), {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Steps every instance with its row of ``actions`` (shape (num_envs, act_dim))."""
        actions = np.ascontiguousarray(actions, dtype=np.float32).reshape(self.num_envs, -1)
        obs, rewards, terminated, truncated, final = self._batch.step(actions)
        info: dict[str, Any] = {}
        if final["obs"]:
            final_obs = np.empty(self.num_envs, dtype=object)
            mask = np.zeros(self.num_envs, dtype=bool)
            for i, o in final["obs"].items():
                final_obs[i] = o
                mask[i] = True
            info["final_obs"] = final_obs
            info["_final_obs"] = mask
            successes = {i: s for i, s in final["success"].items() if s is not None}
            if successes:
                is_success = np.zeros(self.num_envs, dtype=bool)
                has = np.zeros(self.num_envs, dtype=bool)
                for i, s in successes.items():
                    is_success[i] = s
                    has[i] = True
                info["final_info"] = {"is_success": is_success, "_is_success": has}
                info["_final_info"] = has
        return obs, rewards, terminated, truncated, info
