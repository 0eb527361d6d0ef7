"""hippo's service on this machine, started from Python: a replay server and a learner as processes.

``LocalService`` starts ``hippo-replay`` and ``hippo-learner`` (the binaries ``cargo build --release``
makes, found in ``bin_dir``, ``$HIPPO_BIN_DIR`` or on ``PATH``) on free loopback ports with a fresh write
token, and stops them when the ``with`` block ends (the learner writes its last checkpoint first). Actors
connect with its ``replay_url``, ``learner_url`` and ``token``:

    import gymnasium as gym
    import threading
    import hippo
    from hippo.service import LocalService

    make_env = lambda: hippo.KeepObservation(gym.make("Pendulum-v1"), [0, 1])
    with LocalService("configs/gym/pendulum-p-rdpg.toml", "runs/pendulum-p") as service:
        actor = hippo.Actor(make_env, **service.actor_args())
        threading.Thread(target=actor.run, daemon=True).start()
        service.wait_for_evaluation(env_steps=50_000)
    policy = hippo.torch.load_policy("runs/pendulum-p/learner")

The learner's config names the environment's episode shape (``[episode]``: obs_dim, act_dim, horizon), so
the actors run its evaluations; they land in ``<run_dir>/learner/eval.csv`` as a built-in task's do.
"""

from __future__ import annotations

import csv
import os
import secrets
import shutil
import subprocess
import threading
import time
from pathlib import Path
from typing import Any


def find_binary(name: str, bin_dir: str | os.PathLike[str] | None = None) -> Path:
    """The path of hippo binary ``name``: in ``bin_dir``, else ``$HIPPO_BIN_DIR``, else on ``PATH``.

    Raises FileNotFoundError naming the places it looked.
    """
    places = [Path(d) / name for d in (bin_dir, os.environ.get("HIPPO_BIN_DIR")) if d]
    for p in places:
        if p.is_file() and os.access(p, os.X_OK):
            return p
    found = shutil.which(name)
    if found:
        return Path(found)
    looked = ", ".join(str(p) for p in places) or "no bin_dir or HIPPO_BIN_DIR given"
    raise FileNotFoundError(
        f"{name} not found ({looked}; not on PATH either): build it with `cargo build --release -p "
        f"{'replay' if 'replay' in name else 'learner'} --bin {name}` and pass bin_dir='target/release'"
    )


def _read_address(proc: subprocess.Popen[str], name: str, log: Path) -> str:
    line = proc.stdout.readline() if proc.stdout else ""
    if not line.startswith("listening on "):
        proc.wait(timeout=10)
        raise RuntimeError(f"{name} did not start (exit status {proc.returncode}); its log: {log}\n{log.read_text()}")
    return line.split()[-1]


class LocalService:
    """A replay server and a learner on loopback, for actors of this machine.

    Args:
        config: the learner's training config (TOML); ``[episode]`` for an environment only actors step.
        run_dir: holds ``replay/`` (replay's log), ``learner/`` (the learner's run folder: checkpoints,
            eval.csv, TensorBoard events) and both processes' logs. An existing one is resumed.
        overrides: ``KEY=VALUE`` settings over the config, as ``hippo-learner --set`` (e.g. ``run.seed=2``).
        samples_per_insert: replay's rate limiter, sampled episodes per inserted episode (0: off). The
            default 800 is the presets' one update per 4 environment steps at 16-episode batches of
            200-step episodes (updates per step x batch x episode length). Replay's ``spi_tolerance`` is
            the larger of its default 1000 and this ratio (a tolerance below the ratio could hold inserts
            and samples against each other).
        insert_unit: what that ratio counts as one insert, ``"episodes"`` or ``"steps"`` (for environments
            whose episodes vary in length: then ``samples_per_insert`` is sampled episodes per inserted step,
            updates per step x batch).
        bin_dir: where ``hippo-replay`` and ``hippo-learner`` are (see ``find_binary``).
        torch_threads: the learner's libtorch threads (``run.torch_threads``); 0 keeps the config's.
    """

    def __init__(
        self,
        config: str | os.PathLike[str],
        run_dir: str | os.PathLike[str],
        *,
        overrides: list[str] | None = None,
        samples_per_insert: float = 800.0,
        insert_unit: str = "episodes",
        bin_dir: str | os.PathLike[str] | None = None,
        torch_threads: int = 0,
    ) -> None:
        self.config = Path(config)
        if not self.config.is_file():
            raise FileNotFoundError(f"no config at {self.config}")
        self.run_dir = Path(run_dir)
        self.learner_dir = self.run_dir / "learner"
        self.overrides = list(overrides or [])
        if torch_threads:
            self.overrides.append(f"run.torch_threads={int(torch_threads)}")
        if samples_per_insert < 0:
            raise ValueError(f"samples_per_insert must not be negative, got {samples_per_insert}")
        self.samples_per_insert = samples_per_insert
        if insert_unit not in ("episodes", "steps"):
            raise ValueError(f"insert_unit must be 'episodes' or 'steps', got {insert_unit!r}")
        self.insert_unit = insert_unit
        self.replay_bin = find_binary("hippo-replay", bin_dir)
        self.learner_bin = find_binary("hippo-learner", bin_dir)
        self.token = secrets.token_hex(16)
        self.replay_url = self.learner_url = ""
        self._procs: list[tuple[str, subprocess.Popen[str]]] = []
        self.started_at = 0.0

    def __enter__(self) -> LocalService:
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def start(self) -> None:
        """Starts replay, then the learner; returns once both listen."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "HIPPO_TOKEN": self.token, "RUST_LOG": os.environ.get("RUST_LOG", "info")}
        self.started_at = time.monotonic()
        replay_args = [
            str(self.replay_bin),
            "--listen", "127.0.0.1:0",
            "--data-dir", str(self.run_dir / "replay"),
            "--samples-per-insert", str(self.samples_per_insert),
            "--insert-unit", self.insert_unit,
            "--spi-tolerance", str(max(1000.0, self.samples_per_insert)),
            "--no-ipc",
        ]  # fmt: skip
        self.replay_url = "http://" + self._spawn("replay", replay_args, env)
        learner_args = [
            str(self.learner_bin),
            "--config", str(self.config),
            "--run-dir", str(self.learner_dir),
            "--replay", self.replay_url,
            "--listen", "127.0.0.1:0",
            "--metrics-listen", "127.0.0.1:0",
            "--device", "cpu",
        ]  # fmt: skip
        for o in self.overrides:
            learner_args += ["--set", o]
        self.learner_url = "http://" + self._spawn("learner", learner_args, env)

    def _spawn(self, name: str, args: list[str], env: dict[str, str]) -> str:
        log = self.run_dir / f"{name}.log"
        with open(log, "a") as err:
            proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
        self._procs.append((name, proc))
        try:
            address = _read_address(proc, name, log)
        except BaseException:
            self.stop()
            raise
        # Whatever else it prints is read and dropped, so that a full pipe never blocks it.
        threading.Thread(target=lambda: proc.stdout and proc.stdout.read(), daemon=True).start()
        return address

    def actor_args(self) -> dict[str, str]:
        """The keyword arguments that connect a ``hippo.Actor`` to this service."""
        return {"replay": self.replay_url, "learner": self.learner_url, "token": self.token}

    def evaluations(self) -> list[dict[str, float]]:
        """The learner's evaluations so far (``eval.csv``'s rows, numbers as floats), oldest first."""
        path = self.learner_dir / "eval.csv"
        if not path.exists():
            return []
        with open(path) as f:
            return [{k: float(v) if v else float("nan") for k, v in row.items()} for row in csv.DictReader(f)]

    def wait_for_evaluation(
        self, env_steps: int, timeout: float = 3600.0, on_new: Any = None, poll: float = 0.5
    ) -> list[dict[str, float]]:
        """Waits until an evaluation at ``env_steps`` or later is recorded; returns all of them.

        ``on_new(row, seconds)`` is called for each new evaluation with the seconds since ``start``.
        Raises TimeoutError after ``timeout`` seconds, and RuntimeError if a process of the service ends.
        """
        seen, deadline = 0, time.monotonic() + timeout
        while True:
            rows = self.evaluations()
            for row in rows[seen:]:
                if on_new is not None:
                    on_new(row, time.monotonic() - self.started_at)
            seen = len(rows)
            if rows and rows[-1]["env_steps"] >= env_steps:
                return rows
            for name, proc in self._procs:
                if proc.poll() is not None:
                    raise RuntimeError(f"the {name} stopped (exit status {proc.returncode}); see {self.run_dir}/{name}.log")
            if time.monotonic() > deadline:
                raise TimeoutError(f"no evaluation at {env_steps} env steps within {timeout:.0f} s")
            time.sleep(poll)

    def stop(self) -> None:
        """Stops the learner (after its last checkpoint), then replay."""
        for name, proc in reversed(self._procs):
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=120)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        self._procs.clear()
