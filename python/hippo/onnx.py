"""hippo's trained policies as ONNX graphs, one step with the recurrent state as inputs and outputs.

``export_onnx(path, out)`` (and ``./hippo export-onnx RUN --out policy.onnx``, ``python -m hippo.onnx``)
loads a checkpoint's actor with :func:`hippo.torch.load_policy` and writes one greedy step of it:

- LSTM: ``obs, prev_action, h_in, c_in -> action, h_out, c_out``
- GRU, tanh RNN: ``obs, prev_action, h_in -> action, h_out``
- feed-forward (DDPG): ``obs -> action``

``obs`` is ``[N, obs_dim]``, ``prev_action`` ``[N, act_dim]`` (the action of the step before, zeros at an
episode's start: the network reads it), the states ``[1, N, hidden]`` (zeros at an episode's start), all
float32, with ``N`` free. ONNX Runtime runs it:

    >>> import onnxruntime as ort
    >>> s = ort.InferenceSession("policy.onnx")
    >>> action, h, c = s.run(None, {"obs": obs, "prev_action": prev, "h_in": h, "c_in": c})

It needs PyTorch (``pip install './python[torch]'``); running the graph needs only ONNX Runtime.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import torch
from torch import nn

from hippo.torch import Policy, load_policy

__all__ = ["export_onnx", "input_names", "main"]


def input_names(policy: Policy) -> tuple[list[str], list[str]]:
    """The graph's input and output names for ``policy``'s core."""
    if policy.core == "lstm":
        return ["obs", "prev_action", "h_in", "c_in"], ["action", "h_out", "c_out"]
    if policy.core == "none":
        return ["obs"], ["action"]
    return ["obs", "prev_action", "h_in"], ["action", "h_out"]


class _Step(nn.Module):
    """One step of a :class:`Policy` with its state as plain tensors, the form ONNX exports."""

    def __init__(self, policy: Policy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: torch.Tensor, *rest: torch.Tensor) -> tuple[torch.Tensor, ...]:
        p = self.policy
        if p.core == "none":
            action, _ = p(obs[:, None, :], obs.new_zeros(obs.shape[0], 1, p.act_dim))
            return (action[:, 0],)
        prev = rest[0][:, None, :]
        state = (rest[1], rest[2]) if p.core == "lstm" else rest[1]
        action, state = p(obs[:, None, :], prev, state)
        if p.core == "lstm":
            return action[:, 0], state[0], state[1]
        return action[:, 0], state


def export_onnx(path: str | Path, out: str | Path, opset: int = 17) -> Path:
    """Writes the greedy step of the checkpoint at ``path`` (a run folder or a ``ckpt-*`` folder) to the
    ONNX file ``out`` (opset ``opset``) and returns its path."""
    return _export(load_policy(path), Path(out), opset)


def _export(policy: Policy, out: Path, opset: int) -> Path:
    step = _Step(policy).eval()
    n = 1
    example: list[torch.Tensor] = [torch.zeros(n, policy.obs_dim)]
    if policy.core != "none":
        example.append(torch.zeros(n, policy.act_dim))
        example.append(torch.zeros(1, n, policy.hidden))
        if policy.core == "lstm":
            example.append(torch.zeros(1, n, policy.hidden))
    inputs, outputs = input_names(policy)
    batch = {name: {0: "n"} for name in ("obs", "prev_action", "action")}
    batch.update({name: {1: "n"} for name in ("h_in", "c_in", "h_out", "c_out")})
    axes = {name: batch[name] for name in inputs + outputs}
    out.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        # The TorchScript exporter: it writes the recurrent core as ONNX's own LSTM/GRU/RNN operator.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            step,
            tuple(example),
            str(out),
            input_names=inputs,
            output_names=outputs,
            dynamic_axes=axes,
            opset_version=opset,
            dynamo=False,
        )
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m hippo.onnx RUN --out policy.onnx``: see the module's docs."""
    parser = argparse.ArgumentParser(
        prog="hippo export-onnx",
        description="Write a checkpoint's policy as an ONNX graph of one greedy step, with the recurrent "
        "state as inputs and outputs (LSTM: obs, prev_action, h_in, c_in -> action, h_out, c_out).",
    )
    parser.add_argument("run", help="a run folder (its newest checkpoint) or a ckpt-* folder")
    parser.add_argument("--out", required=True, help="the .onnx file to write")
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")
    args = parser.parse_args(argv)
    try:
        policy = load_policy(args.run)
        out = _export(policy, Path(args.out), args.opset)
    except (FileNotFoundError, ValueError) as e:
        print(f"hippo export-onnx: {e}", file=sys.stderr)
        return 1
    names = input_names(policy)
    print(f"wrote {out}: {', '.join(names[0])} -> {', '.join(names[1])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
