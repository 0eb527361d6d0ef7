"""hippo.torch.load_policy and hippo.onnx.export_onnx: a checkpoint's actor as PyTorch layers, and as an ONNX
graph run by ONNX Runtime, gives the actions that hippo's own policy gave on recorded greedy episodes
(hippo eval --steps-csv), for each kind of network."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

import hippo.onnx as hx
import hippo.torch as ht

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(os.environ.get("HIPPO_ACTOR_BIN", ROOT / "target" / "debug" / "hippo-actor")).parent
HIPPO = BIN / "hippo"

TINY = """
[task]
name = "{task}"
frame_size = 16
[agent]
algorithm = "{algorithm}"
obs_scale = {obs_scale}
[agent.actor]
core = "{core}"
hidden = 12
obs_embed = 10
act_embed = 4
head = [16, 8]
skip = {skip}
conv = [{{ channels = 4, kernel = 3, stride = 2 }}, {{ channels = 6, kernel = 3, stride = 2 }}]
[agent.critic]
hidden = 8
obs_embed = 8
act_embed = 4
head = [16]
conv = [{{ channels = 4, kernel = 3, stride = 2 }}]
[run]
batch_episodes = 2
eval_episodes = 2
torch_threads = 1
[embedded]
env_steps = {steps}
warmup_episodes = 1
updates_per_env_step = 0.02
"""

CASES = {
    # RDPG with an LSTM, the head reading the embedding beside the state, observations scaled.
    "lstm-skip-scaled": dict(task="pendulum", algorithm="rdpg", core="lstm", skip="true", obs_scale="[2.0, 0.5]", steps=600),
    # RSVG(0): a Gaussian policy whose greedy action is tanh of its mean; a GRU core.
    "gru-rsvg0": dict(task="cartpole", algorithm="rsvg0", core="gru", skip="false", obs_scale="[]", steps=600),
    "rnn": dict(task="reacher", algorithm="rdpg", core="rnn", skip="false", obs_scale="[]", steps=400),
    # DDPG: feed-forward, no previous action read.
    "ddpg": dict(task="pendulum", algorithm="ddpg", core="lstm", skip="false", obs_scale="[]", steps=600),
    # Pixels: the conv encoder before the LSTM.
    "pixels": dict(task="pixel-pendulum", algorithm="rdpg", core="lstm", skip="false", obs_scale="[]", steps=300),
}


def _hippo(*args: str) -> None:
    if not HIPPO.exists():
        pytest.fail(f"{HIPPO} is missing: build it with `cargo build -p cli --bin hippo`")
    out = subprocess.run([str(HIPPO), *args], capture_output=True, text=True, env={**os.environ, "RUST_LOG": "warn"})
    assert out.returncode == 0, out.stderr


def _recorded(path: Path) -> dict[int, dict[str, np.ndarray]]:
    """hippo eval's --steps-csv, per episode: observations [T, obs_dim] and actions [T, act_dim]."""
    rows = list(csv.DictReader(path.open()))
    out: dict[int, dict[str, list]] = {}
    for r in rows:
        e = out.setdefault(int(r["episode"]), {"obs": [], "act": []})
        e["obs"].append([float(r[k]) for k in r if k.startswith("obs")])
        e["act"].append([float(r[k]) for k in r if k.startswith("action")])
    return {k: {n: np.asarray(v, dtype=np.float32) for n, v in e.items()} for k, e in out.items()}


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_torch_module_and_the_onnx_graph_act_as_hippos_policy(tmp_path, case):
    config = tmp_path / "config.toml"
    config.write_text(TINY.format(**CASES[case]))
    run = tmp_path / "run"
    _hippo("train", "--config", str(config), "--run-dir", str(run), "--device", "cpu")
    steps = tmp_path / "steps.csv"
    _hippo("eval", str(run), "--episodes", "2", "--steps-csv", str(steps))
    recorded = _recorded(steps)
    assert sorted(recorded) == [0, 1]

    policy = ht.load_policy(run)
    assert isinstance(policy, torch.nn.Module)
    assert {type(m) for m in policy.modules()} >= {torch.nn.Linear}
    expected_core = {"lstm": torch.nn.LSTM, "gru": torch.nn.GRU, "rnn": torch.nn.RNN}
    if CASES[case]["algorithm"] != "ddpg":
        assert isinstance(policy.rnn, expected_core[CASES[case]["core"]])
    if case == "pixels":
        assert any(isinstance(m, torch.nn.Conv2d) for m in policy.modules())
    for episode in recorded.values():
        obs, act = torch.from_numpy(episode["obs"]), torch.from_numpy(episode["act"])
        assert obs.shape[1] == policy.obs_dim and act.shape[1] == policy.act_dim
        # Whole sequences, the previous action zeros before the first step.
        prev = torch.cat([torch.zeros(1, policy.act_dim), act[:-1]])
        with torch.no_grad():
            seq, _ = policy(obs[None], prev[None])
        np.testing.assert_allclose(seq[0].numpy(), act.numpy(), rtol=0, atol=1e-5)
        # Step by step with the carried state, as an actor runs it.
        state = policy.initial_state()
        for t in range(len(obs)):
            a, state = policy.step(obs[t], state)
            np.testing.assert_allclose(a.numpy(), act[t].numpy(), rtol=0, atol=1e-5)

    # The ONNX graph of one step, its state fed back, in ONNX Runtime; both episodes side by side (N = 2).
    path = hx.export_onnx(run, tmp_path / "policy.onnx")
    onnx.checker.check_model(str(path))
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    inputs, outputs = hx.input_names(policy)
    assert [i.name for i in session.get_inputs()] == inputs
    assert [o.name for o in session.get_outputs()] == outputs
    obs = np.stack([recorded[0]["obs"], recorded[1]["obs"]])  # [2, T, obs_dim]
    act = np.stack([recorded[0]["act"], recorded[1]["act"]])
    feed = {"prev_action": np.zeros((2, policy.act_dim), np.float32)}
    for name in inputs[2:]:
        feed[name] = np.zeros((1, 2, policy.hidden), np.float32)
    for t in range(obs.shape[1]):
        feed["obs"] = obs[:, t]
        got = session.run(None, {k: v for k, v in feed.items() if k in inputs})
        np.testing.assert_allclose(got[0], act[:, t], rtol=0, atol=1e-5)
        feed["prev_action"] = got[0]
        for name, value in zip(outputs[1:], got[1:]):
            feed[name.replace("_out", "_in")] = value


def test_export_onnx_from_the_command_line_names_a_missing_checkpoint(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "hippo.onnx", str(tmp_path), "--out", str(tmp_path / "p.onnx")],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 1 and "neither a checkpoint" in out.stderr, out.stderr
    assert not (tmp_path / "p.onnx").exists()


def test_load_policy_names_what_is_wrong(tmp_path):
    with pytest.raises(FileNotFoundError, match="neither a checkpoint"):
        ht.load_policy(tmp_path)
    ckpt = tmp_path / "checkpoints" / "ckpt-0000000001"
    ckpt.mkdir(parents=True)
    (ckpt / "state.json").write_text('{"agent": {"algorithm": "rdpg", "actor": {}}}')
    (ckpt / "weights.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{}")
    with pytest.raises(ValueError, match="header runs past the end"):
        ht.load_policy(tmp_path)
