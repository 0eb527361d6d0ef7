"""Wrappers for any Gymnasium environment with Box observations."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class KeepObservation(gym.ObservationWrapper[np.ndarray, np.ndarray, np.ndarray], gym.utils.RecordConstructorArgs):
    """Keeps the observation features at ``indices`` (in that order) and drops the rest.

    A partially observed version of any Box-observation environment, in the shape pomdp-baselines uses:
    ``KeepObservation(gym.make("Pendulum-v1"), [0, 1])`` is Pendulum-P (cos θ, sin θ; no angular velocity),
    ``KeepObservation(gym.make("Pendulum-v1"), [2])`` is Pendulum-V (the velocity only).

    Raises:
        TypeError: the observation space is not a one-dimensional Box.
        ValueError: ``indices`` is empty, repeats an index or names one outside the observation.
    """

    def __init__(self, env: gym.Env, indices: Sequence[int]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, indices=[int(i) for i in indices])
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise TypeError(f"KeepObservation needs a one-dimensional Box observation space, got {space}")
        keep = [int(i) for i in indices]
        if not keep:
            raise ValueError("KeepObservation needs at least one index to keep")
        if len(set(keep)) != len(keep):
            raise ValueError(f"KeepObservation indices repeat: {keep}")
        bad = [i for i in keep if not 0 <= i < space.shape[0]]
        if bad:
            raise ValueError(f"KeepObservation indices {bad} are outside the observation (size {space.shape[0]})")
        self.indices = np.asarray(keep, dtype=np.intp)
        self.observation_space = spaces.Box(space.low[self.indices], space.high[self.indices], dtype=space.dtype)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return np.asarray(observation)[self.indices]
