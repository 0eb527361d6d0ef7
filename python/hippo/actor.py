"""Any Gymnasium environment as a hippo actor.

``Actor`` steps environments with the learner's newest policy snapshot, run in Rust by hippo's ``policy``
crate (no PyTorch needed), with hippo-actor's exploration noise, and streams every whole episode to the
replay server over gRPC. It is hippo-actor's own loop (``actor::process``): it keeps each episode until
replay acknowledges it, resends after a reconnect with backoff, asks replay where a fixed ``actor_id``'s
numbering stopped, and appends acknowledgements to ``ack_log``. Actions in [-1, 1] are mapped onto the
environment's action bounds; ``terminated`` stays apart from ``truncated``, so the learner does not
bootstrap past a terminal step; an episode that reaches the horizon is cut there as a truncation.

    import gymnasium as gym
    import hippo

    actor = hippo.Actor(
        lambda: hippo.KeepObservation(gym.make("Pendulum-v1"), [0, 1]),
        replay="http://127.0.0.1:50051", learner="http://127.0.0.1:50052", token="...",
    )
    actor.run()          # until Ctrl-C; max_episodes=N stops after N acknowledged episodes

From the command line: ``python -m hippo.actor --env Pendulum-v1 --keep 0,1 --replay URL --learner URL``;
SIGTERM and SIGINT stop it as Ctrl-C does.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hippo._hippo import run_actor


class _Adapter:
    """What the Rust side calls: ``reset(seed) -> obs`` and ``step(action in [-1, 1]) -> (obs, reward,
    terminated, truncated, success)``, observations as float32 vectors."""

    def __init__(self, env: gym.Env) -> None:
        self.env = env
        space = env.action_space
        self.low = space.low.astype(np.float64)
        self.high = space.high.astype(np.float64)
        self.dtype = space.dtype

    def reset(self, seed: int) -> np.ndarray:
        obs, _ = self.env.reset(seed=int(seed))
        return np.asarray(obs, dtype=np.float32).reshape(-1)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, bool | None]:
        scaled = self.low + (np.asarray(action, dtype=np.float64) + 1.0) * 0.5 * (self.high - self.low)
        obs, reward, terminated, truncated, info = self.env.step(scaled.astype(self.dtype))
        success = info.get("is_success") if isinstance(info, dict) else None
        return (
            np.asarray(obs, dtype=np.float32).reshape(-1),
            float(reward),
            bool(terminated),
            bool(truncated),
            None if success is None else bool(success),
        )


def check_env_spaces(env: gym.Env) -> tuple[int, int]:
    """The observation and action sizes of an environment an actor can step, or a TypeError that says why
    not: both spaces must be one-dimensional Boxes, the action bounds finite."""
    obs, act = env.observation_space, env.action_space
    if not isinstance(obs, spaces.Box) or len(obs.shape) != 1:
        raise TypeError(f"hippo.Actor needs a one-dimensional Box observation space, got {obs}")
    if not isinstance(act, spaces.Box) or len(act.shape) != 1:
        raise TypeError(f"hippo.Actor needs a one-dimensional Box action space, got {act}")
    if not (np.isfinite(act.low).all() and np.isfinite(act.high).all()):
        raise TypeError(f"hippo.Actor maps actions from [-1, 1] onto finite bounds; {act} has infinite ones")
    return int(obs.shape[0]), int(act.shape[0])


class Actor:
    """An actor process for any Gymnasium environment with Box observations and actions.

    Args:
        make_env: builds one environment (called ``envs`` times).
        replay: the replay server's gRPC URL (``https://`` with ``tls_ca``).
        learner: the learner's gRPC URL for policy snapshots; without one the actor acts randomly.
        token: the shared write token replay checks.
        tls_ca: a CA certificate (PEM file) for ``https://`` URLs.
        actor_id: a fixed id (continues its numbering where replay says it stopped); default a random one.
        seed: seeds the episodes (``policy::rollout::training_seed``) and the noise.
        noise: hippo-actor's exploration noise: ``{"kind": "gaussian", "sigma": 0.1}`` (the default),
            ``{"kind": "ou", "theta": 0.15, "sigma": 0.2}`` or ``{"kind": "none"}``.
        warmup_episodes: episodes of random actions first (and until a snapshot arrives).
        max_episodes: stop once this many episodes are acknowledged (0: run until stopped).
        envs: environment instances, stepped side by side with one batched policy step.
        max_episode_steps: the horizon T (default the environment's ``spec.max_episode_steps``, else the
            ``horizon`` of a hippo task's environment).
        ack_log: a file (or directory) to append every acknowledgement to, as hippo-actor's ``--ack-log``.
        evaluate: also run this actor's share of the learner's evaluations, on an instance of its own
            (``make_env`` is called once more): greedy episodes of the snapshot the learner names, on
            seeds it hands out, their returns reported back. Only a learner whose config names an
            ``[episode]`` shape asks for them (it cannot step the environment itself); one with a built-in
            task says so, and the actor then only trains.

    Raises:
        TypeError: the environment's spaces are not one-dimensional Boxes with finite action bounds.
        ValueError: no horizon, or a bad argument.
    """

    def __init__(
        self,
        make_env: Callable[[], gym.Env],
        *,
        replay: str = "http://127.0.0.1:50051",
        learner: str | None = None,
        token: str | None = None,
        tls_ca: str | os.PathLike[str] | None = None,
        actor_id: int | None = None,
        seed: int = 0,
        noise: dict[str, Any] | None = None,
        warmup_episodes: int = 5,
        max_episodes: int = 0,
        envs: int = 1,
        max_episode_steps: int | None = None,
        ack_log: str | os.PathLike[str] | None = None,
        evaluate: bool = True,
    ) -> None:
        if not 1 <= int(envs) <= 4096:
            raise ValueError(f"envs must be between 1 and 4096, got {envs}")
        self.envs = [make_env() for _ in range(int(envs))]
        sizes = {check_env_spaces(env) for env in self.envs}
        if len(sizes) != 1:
            raise ValueError(f"make_env built environments of different sizes: {sorted(sizes)}")
        self.obs_dim, self.act_dim = sizes.pop()
        env = self.envs[0]
        horizon = max_episode_steps if max_episode_steps is not None else getattr(env.spec, "max_episode_steps", None)
        if horizon is None:
            # hippo's own tasks truncate at their horizon themselves (their ids register none).
            horizon = getattr(env.unwrapped, "horizon", None)
        if horizon is None or int(horizon) < 1:
            raise ValueError("give max_episode_steps: the environment's spec names no horizon")
        self.horizon = int(horizon)
        self.label = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
        self.eval_env: gym.Env | None = None
        if evaluate and learner is not None:
            self.eval_env = make_env()
            if check_env_spaces(self.eval_env) != (self.obs_dim, self.act_dim):
                raise ValueError("make_env built an evaluation environment of other sizes than the first")
        self.config: dict[str, Any] = {
            "task": {"name": "external"},
            "replay": replay,
            "seed": int(seed),
            "warmup_episodes": int(warmup_episodes),
            "max_episodes": int(max_episodes),
            "envs": int(envs),
            "noise": noise if noise is not None else {"kind": "gaussian", "sigma": 0.1},
        }
        for key, value in (("learner", learner), ("token", token), ("actor_id", actor_id)):
            if value is not None:
                self.config[key] = value
        for key, value in (("tls_ca", tls_ca), ("ack_log", ack_log)):
            if value is not None:
                self.config[key] = os.fspath(value)

    def run(self) -> dict[str, int]:
        """Acts and streams episodes until ``max_episodes`` are acknowledged, Ctrl-C or an error.

        Returns the counters ``steps``, ``episodes``, ``acked`` and ``policy_version``. Raises RuntimeError
        with the actor's message when replay refuses the token or an episode, or the environment returns
        something an episode cannot hold (a wrong size, NaN); what was acknowledged before stays stored.
        """
        adapters = [_Adapter(env) for env in self.envs]
        evaluator = _Adapter(self.eval_env) if self.eval_env is not None else None
        config = json.dumps(self.config)
        return run_actor(adapters, self.obs_dim, self.act_dim, self.horizon, self.label, config, evaluator)


def stop_on_signals() -> None:
    """Makes SIGTERM (what ``docker stop`` and ``kill`` send) and SIGINT stop an actor as Ctrl-C does.

    SIGINT gets Python's own handler even where the process started with it ignored (as commands started
    in the background of a script do), so that the actor stops on it either way.
    """

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)


def main(argv: list[str] | None = None) -> None:
    """``python -m hippo.actor``: one Gymnasium environment (by id) as an actor."""
    ap = argparse.ArgumentParser(prog="python -m hippo.actor", description=main.__doc__)
    ap.add_argument("--env", required=True, help="a Gymnasium id, e.g. Pendulum-v1 or hippo/Reacher-v0")
    ap.add_argument("--keep", help="observation indices to keep, e.g. 0,1 (hippo.KeepObservation)")
    ap.add_argument("--replay", default=os.environ.get("HIPPO_REPLAY_URL", "http://127.0.0.1:50051"))
    ap.add_argument("--learner", default=os.environ.get("HIPPO_LEARNER_URL"))
    ap.add_argument("--token", default=os.environ.get("HIPPO_TOKEN"))
    ap.add_argument("--tls-ca", default=os.environ.get("HIPPO_TLS_CA"))
    ap.add_argument("--actor-id", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--warmup-episodes", type=int, default=5)
    ap.add_argument("--max-episodes", type=int, default=0, help="0: run until stopped")
    ap.add_argument("--envs", type=int, default=1)
    ap.add_argument("--max-episode-steps", type=int, default=None)
    ap.add_argument("--ack-log", default=os.environ.get("HIPPO_ACK_LOG"))
    ap.add_argument(
        "--no-evaluate",
        action="store_true",
        help="run none of the learner's evaluation episodes (by default the actor runs its share of them)",
    )
    args = ap.parse_args(argv)
    stop_on_signals()

    import hippo  # noqa: F401  (registers the hippo/ ids)
    from hippo.wrappers import KeepObservation

    def make_env() -> gym.Env:
        env = gym.make(args.env)
        if args.keep:
            env = KeepObservation(env, [int(i) for i in args.keep.split(",")])
        return env

    actor = Actor(
        make_env,
        replay=args.replay,
        learner=args.learner,
        token=args.token,
        tls_ca=args.tls_ca,
        actor_id=args.actor_id,
        seed=args.seed,
        warmup_episodes=args.warmup_episodes,
        max_episodes=args.max_episodes,
        envs=args.envs,
        max_episode_steps=args.max_episode_steps,
        ack_log=args.ack_log,
        evaluate=not args.no_evaluate,
    )
    try:
        stats = actor.run()
    except KeyboardInterrupt:
        return
    print(json.dumps(stats))


if __name__ == "__main__":
    main()
