"""hippo from Python: memory-based control (Heess et al. 2015) with hippo's tasks as Gymnasium environments.

The package has a Rust core (``hippo._hippo``, built by maturin) and thin Python classes over it:

- ``hippo.envs``: every hippo task and its ``full`` oracle variant as a ``gymnasium.Env``, registered under
  the ``hippo/`` namespace, e.g. ``gymnasium.make("hippo/WaterMaze-v0")`` or
  ``gymnasium.make("hippo/ReacherFull-v0", render_mode="rgb_array")``. ``hippo.envs.ENV_IDS`` lists them.
- ``hippo.vector.HippoVectorEnv``: N instances of one task stepped in Rust in one call, with the GIL
  released, as a ``gymnasium.vector.VectorEnv``.
- ``hippo.Actor``: any Gymnasium environment with Box spaces as an actor of the service: it acts with the
  learner's newest snapshot (run in Rust) and streams whole episodes to replay over gRPC.
- ``hippo.wrappers.KeepObservation``: keep some observation features of any Box-observation environment
  and drop the rest (for example Pendulum-v1 without its angular velocity).
- ``hippo.torch.load_policy``: a checkpoint's actor as a ``torch.nn.Module`` of PyTorch's own layers
  (``import hippo.torch``; it needs PyTorch, which ``import hippo`` does not).
- ``hippo.Task``, ``hippo.TaskBatch``, ``hippo.task_names``: the Rust objects themselves.

Every task takes actions in [-1, 1] per dimension and ends every episode ``truncated`` at its horizon T;
the same seed and actions give the same episode on every machine. ``docs/python.md`` documents each class.
"""

from typing import TYPE_CHECKING

from hippo._hippo import EVAL_SEED_BASE, TEST_SEED_BASE, Task, TaskBatch, __version__, task_names
from hippo import envs, vector, wrappers
from hippo.envs import ENV_IDS, HippoEnv, register_envs
from hippo.vector import HippoVectorEnv
from hippo.wrappers import KeepObservation

if TYPE_CHECKING:
    from hippo.actor import Actor

register_envs()


def __getattr__(name: str) -> object:
    # hippo.actor is imported on first use, so that ``python -m hippo.actor`` runs it as a fresh module.
    if name in ("Actor", "actor"):
        import importlib

        module = importlib.import_module("hippo.actor")
        return module if name == "actor" else module.Actor
    raise AttributeError(f"module 'hippo' has no attribute {name!r}")

__all__ = [
    "Actor",
    "ENV_IDS",
    "EVAL_SEED_BASE",
    "HippoEnv",
    "HippoVectorEnv",
    "KeepObservation",
    "Task",
    "TaskBatch",
    "TEST_SEED_BASE",
    "__version__",
    "actor",
    "envs",
    "register_envs",
    "task_names",
    "vector",
    "wrappers",
]
