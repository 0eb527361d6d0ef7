"""hippo's trained policies as PyTorch modules, built from PyTorch's own layers.

``load_policy(path)`` reads a checkpoint that ``hippo train`` or ``hippo-learner`` wrote (a run folder, whose
newest checkpoint is taken, or one ``ckpt-*`` folder) and returns a :class:`Policy`: ``nn.Linear``
embeddings, an ``nn.LSTM``, ``nn.GRU`` or ``nn.RNN`` core (none for DDPG), ``nn.Conv2d`` layers for pixel
tasks, and the MLP head, holding the actor's weights. It computes the function of the actors' plain-Rust
policy: its greedy action is ``tanh`` of the output layer (of its mean, for RSVG(0)'s Gaussian policy).

    >>> policy = hippo.torch.load_policy("runs/pendulum-rdpg-seed0")
    >>> state = policy.initial_state()
    >>> action, state = policy.step(torch.as_tensor(obs), state)   # one step, the state carried
    >>> actions, _ = policy(obs_seq, prev_actions)                 # whole sequences [N, T, ...]

PyTorch is imported here only: ``import hippo`` does not need it. Everything the module needs is in the
checkpoint (``state.json``'s agent config, ``weights.safetensors``) and, for pixel tasks, the run folder's
``config.toml`` (the task, whose frame size the conv encoder reads).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = ["Policy", "evaluate", "load_policy", "newest_checkpoint"]


def newest_checkpoint(path: str | Path) -> Path:
    """``path`` itself if it is a checkpoint folder (it holds ``state.json``), else the newest
    ``ckpt-*`` folder of ``path/checkpoints`` (checkpoints are named by learner updates)."""
    p = Path(path)
    if (p / "state.json").is_file():
        return p
    found = sorted(c for c in (p / "checkpoints").glob("ckpt-*") if c.is_dir() and not c.name.endswith(".tmp"))
    found = [c for c in found if (c / "state.json").is_file()]
    if not found:
        raise FileNotFoundError(f"{p}: neither a checkpoint (no state.json) nor a run folder with checkpoints/ckpt-*")
    return found[-1]


def _read_safetensors(path: Path) -> dict[str, np.ndarray]:
    data = path.read_bytes()
    if len(data) < 8:
        raise ValueError(f"{path}: too short for a safetensors file")
    (n,) = struct.unpack("<Q", data[:8])
    if 8 + n > len(data):
        raise ValueError(f"{path}: its header runs past the end of the file")
    header = json.loads(data[8 : 8 + n])
    body = memoryview(data)[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        if info["dtype"] != "F32":
            raise ValueError(f"{path}: tensor {name} is {info['dtype']}, not F32")
        start, end = info["data_offsets"]
        out[name] = np.frombuffer(body[start:end], dtype="<f4").reshape(info["shape"]).copy()
    return out


def _task_frame(run_dir: Path) -> tuple[int, int] | None:
    """The frame (height, width) of the run's task, from its config.toml; None for low-dimensional tasks."""
    config = run_dir / "config.toml"
    try:
        import tomllib  # Python 3.11+
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    task = tomllib.loads(config.read_text()).get("task")
    if task is None:  # an [episode] shape: an environment of the actors', no frame of hippo's
        return None
    from hippo._hippo import Task

    spec = Task(task["name"], task.get("full", False), task.get("frame_size", 32)).spec
    return tuple(spec["frame"]) if spec["frame"] else None


class Policy(nn.Module):
    """A hippo actor network in PyTorch layers.

    ``forward(obs, prev_action, state=None) -> (action, state)`` runs whole sequences: ``obs``
    ``[N, T, obs_dim]``, ``prev_action`` ``[N, T, act_dim]`` (the action before each step, zeros before the
    first), ``state`` the core's ``(h, c)`` (LSTM) or ``h`` (GRU, RNN), each ``[1, N, hidden]``, or None for
    zeros; ``action`` is ``[N, T, act_dim]`` in [-1, 1]. ``step(obs, state)`` takes one step of one or more
    episodes and carries the previous action in its state. Attributes: ``obs_dim``, ``act_dim``, ``core``
    (``"lstm"``, ``"gru"``, ``"rnn"`` or ``"none"``), ``hidden``, ``gaussian``, ``frame``.
    """

    def __init__(self, arch: dict[str, Any]) -> None:
        super().__init__()
        self.obs_dim: int = arch["obs_dim"]
        self.act_dim: int = arch["act_dim"]
        self.core_kind: str = arch["core"]
        self.hidden: int = arch["hidden"]
        self.skip: bool = arch["skip"]
        self.gaussian: bool = arch["gaussian"]
        self.frame: tuple[int, int] | None = arch["frame"]
        self.conv = nn.ModuleList()
        embed_in = self.obs_dim
        if self.frame is not None:
            h, w = self.frame
            channels = 1
            for layer in arch["conv"]:
                self.conv.append(nn.Conv2d(channels, layer["channels"], layer["kernel"], stride=layer["stride"]))
                channels = layer["channels"]
                h, w = (h - layer["kernel"]) // layer["stride"] + 1, (w - layer["kernel"]) // layer["stride"] + 1
            embed_in = channels * h * w + self.obs_dim - self.frame[0] * self.frame[1]
        self.obs_embed = nn.Linear(embed_in, arch["obs_embed"])
        features = arch["obs_embed"]
        self.act_embed: nn.Linear | None = None
        self.rnn: nn.Module | None = None
        if self.core_kind != "none":
            self.act_embed = nn.Linear(self.act_dim, arch["act_embed"])
            kind = {"lstm": nn.LSTM, "gru": nn.GRU, "rnn": nn.RNN}[self.core_kind]
            self.rnn = kind(arch["obs_embed"] + arch["act_embed"], self.hidden, batch_first=True)
            features = self.hidden + (arch["obs_embed"] if self.skip else 0)
        self.head = nn.ModuleList()
        for width in arch["head"]:
            self.head.append(nn.Linear(features, width))
            features = width
        self.out = nn.Linear(features, self.act_dim * (2 if self.gaussian else 1))

    @property
    def core(self) -> str:
        """The recurrent core: ``"lstm"``, ``"gru"``, ``"rnn"`` or ``"none"``."""
        return self.core_kind

    def initial_state(self, batch: int = 1) -> dict[str, torch.Tensor]:
        """The state before an episode's first step, for ``batch`` episodes: zeros (and a zero previous
        action), as the actors start every episode."""
        z = torch.zeros(1, batch, self.hidden)
        state = {"prev_action": torch.zeros(batch, self.act_dim)}
        if self.core_kind == "lstm":
            state["h"], state["c"] = z, z.clone()
        elif self.core_kind != "none":
            state["h"] = z
        return state

    def forward(
        self, obs: torch.Tensor, prev_action: torch.Tensor, state: Any = None
    ) -> tuple[torch.Tensor, Any]:
        n, t = obs.shape[0], obs.shape[1]
        x = obs
        if self.frame is not None:
            fh, fw = self.frame
            z = obs[..., : fh * fw].reshape(n * t, 1, fh, fw)
            for conv in self.conv:
                z = torch.relu(conv(z))
            x = torch.cat([z.reshape(n, t, -1), obs[..., fh * fw :]], dim=2)
        e = torch.relu(self.obs_embed(x))
        features = e
        if self.rnn is not None and self.act_embed is not None:
            inputs = torch.cat([e, torch.relu(self.act_embed(prev_action))], dim=2)
            features, state = self.rnn(inputs, state)
            if self.skip:
                features = torch.cat([features, e], dim=2)
        z = features
        for layer in self.head:
            z = torch.relu(layer(z))
        out = self.out(z)
        return torch.tanh(out[..., : self.act_dim]), state

    @torch.no_grad()
    def step(self, obs: torch.Tensor, state: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One greedy step: ``obs`` ``[obs_dim]`` or ``[N, obs_dim]``, ``state`` from :meth:`initial_state` or
        the last step. Returns the action (same leading shape) and the next state."""
        single = obs.dim() == 1
        o = obs.reshape(-1, 1, self.obs_dim).float()
        prev = state["prev_action"].reshape(-1, 1, self.act_dim)
        core = None
        if self.core_kind == "lstm":
            core = (state["h"], state["c"])
        elif self.core_kind != "none":
            core = state["h"]
        action, core = self.forward(o, prev, core)
        action = action[:, 0]
        nxt = {"prev_action": action}
        if self.core_kind == "lstm":
            nxt["h"], nxt["c"] = core
        elif self.core_kind != "none":
            nxt["h"] = core
        return (action[0] if single else action), nxt


def load_policy(path: str | Path) -> Policy:
    """The actor of the checkpoint at ``path`` (a run folder: its newest checkpoint; or a ``ckpt-*`` folder)
    as a :class:`Policy` in evaluation mode. Raises ``FileNotFoundError`` or ``ValueError`` naming what is
    missing or does not fit."""
    ckpt = newest_checkpoint(path)
    state = json.loads((ckpt / "state.json").read_text())
    agent = state["agent"]
    net = agent["actor"]
    tensors = _read_safetensors(ckpt / "weights.safetensors")
    actor = {k[len("actor.") :]: v for k, v in tensors.items() if k.startswith("actor.")}
    if "obs_embed.weight" not in actor:
        raise ValueError(f"{ckpt}: weights.safetensors holds no actor (no actor.obs_embed.weight)")
    core = "none" if agent["algorithm"] == "ddpg" else net["core"]
    has_conv = "conv0.weight" in actor
    frame = _task_frame(ckpt.parent.parent) if has_conv else None
    if core == "none":
        act_dim = actor["out.weight"].shape[0] // (2 if agent["algorithm"] == "rsvg0" else 1)
    else:
        act_dim = actor["act_embed.weight"].shape[1]
    obs_scale = agent.get("obs_scale") or []
    if frame is None:
        obs_dim = actor["obs_embed.weight"].shape[1]
    else:
        obs_dim = frame[0] * frame[1] + (
            actor["obs_embed.weight"].shape[1] - _conv_out(frame, net["conv"])
        )
    arch = {
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "core": core,
        "hidden": net["hidden"],
        "skip": bool(net["skip"]) and core != "none",
        "obs_embed": net["obs_embed"],
        "act_embed": net["act_embed"],
        "head": net["head"],
        "conv": net["conv"] if frame is not None else [],
        "frame": frame,
        "gaussian": agent["algorithm"] == "rsvg0",
    }
    policy = Policy(arch)
    state_dict = {}
    for name, value in actor.items():
        t = torch.from_numpy(value)
        if name.startswith("conv"):
            i, _, rest = name[len("conv") :].partition(".")
            name = f"conv.{i}.{rest}"
        elif name.startswith("core."):
            name = "rnn." + name[len("core.") :]
        elif name == "obs_embed.weight" and obs_scale:
            # The actor multiplies observation feature j by obs_scale[j] before its embedding reads it.
            if len(obs_scale) != t.shape[1]:
                raise ValueError(f"{ckpt}: obs_scale has {len(obs_scale)} factors for {t.shape[1]} features")
            t = t * torch.tensor(obs_scale, dtype=torch.float32)
        state_dict[name] = t
    missing, unexpected = policy.load_state_dict(state_dict, strict=False)
    if missing or unexpected:
        raise ValueError(f"{ckpt}: the actor's tensors do not fit its config: missing {missing}, unexpected {unexpected}")
    return policy.eval()


def _conv_out(frame: tuple[int, int], conv: list[dict[str, int]]) -> int:
    """Features of the conv encoder's last layer for a ``frame`` (no padding, as the actor's)."""
    h, w = frame
    channels = 1
    for layer in conv:
        h, w = (h - layer["kernel"]) // layer["stride"] + 1, (w - layer["kernel"]) // layer["stride"] + 1
        channels = layer["channels"]
    return channels * h * w


def evaluate(
    policy: Policy,
    make_env: Any,
    episodes: int = 100,
    seed_base: int | None = None,
    max_episode_steps: int | None = None,
) -> list[dict[str, Any]]:
    """Greedy episodes of ``policy`` on environments from ``make_env``, reset with seeds ``seed_base + i``
    (default ``hippo.TEST_SEED_BASE``, the held-out test set that no training-time evaluation uses).

    Actions in [-1, 1] are mapped onto the environment's action bounds, as ``hippo.Actor`` maps them. An
    episode ends when the environment terminates or truncates it, or at ``max_episode_steps``. Returns one
    dict per episode: ``seed``, ``steps``, ``return``, ``terminated``, ``success`` (``info["is_success"]``
    at the last step, or None).
    """
    from hippo._hippo import TEST_SEED_BASE

    base = TEST_SEED_BASE if seed_base is None else int(seed_base)
    env = make_env()
    low = np.asarray(env.action_space.low, np.float64)
    high = np.asarray(env.action_space.high, np.float64)
    rows = []
    for i in range(int(episodes)):
        obs, _ = env.reset(seed=base + i)
        state, ret, t, done, info = policy.initial_state(), 0.0, 0, False, {}
        terminated = False
        while not done:
            action, state = policy.step(torch.as_tensor(np.asarray(obs, np.float32)), state)
            scaled = low + (action.numpy().astype(np.float64) + 1.0) * 0.5 * (high - low)
            obs, reward, terminated, truncated, info = env.step(scaled.astype(env.action_space.dtype))
            ret, t = ret + float(reward), t + 1
            done = terminated or truncated or (max_episode_steps is not None and t >= max_episode_steps)
        success = info.get("is_success") if isinstance(info, dict) else None
        rows.append({"seed": base + i, "steps": t, "return": ret, "terminated": bool(terminated), "success": success})
    env.close()
    return rows
