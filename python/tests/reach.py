"""A Gymnasium environment hippo never saw, small enough to learn in a test (test_service.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Reach(gym.Env):
    """A point on a line moves by a quarter of its action per step towards a goal drawn from the seed; it
    observes the goal's offset, and is paid minus the distance. 20 steps, then truncated. Hidden nothing:
    a feed-forward agent learns it in a few thousand steps, where random actions score about -12."""

    metadata: dict = {"render_modes": []}

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.spec = gym.envs.registration.EnvSpec("Reach-v0", max_episode_steps=20)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.goal, self.t = 0.0, float(self.np_random.uniform(-1.0, 1.0)), 0
        return np.array([self.goal - self.x], np.float32), {}

    def step(self, action):
        self.x += 0.25 * float(np.clip(action[0], -1.0, 1.0))
        self.t += 1
        return np.array([self.goal - self.x], np.float32), -abs(self.goal - self.x), False, self.t >= 20, {}


if __name__ == "__main__":
    # An actor process on it: python reach.py (the service's URLs and token from HIPPO_* variables).
    import os

    import hippo
    from hippo.actor import stop_on_signals

    stop_on_signals()
    hippo.Actor(
        Reach,
        replay=os.environ["HIPPO_REPLAY_URL"],
        learner=os.environ["HIPPO_LEARNER_URL"],
        token=os.environ["HIPPO_TOKEN"],
        warmup_episodes=5,
    ).run()
