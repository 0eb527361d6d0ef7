"""The learner update of `hippo bench-learner` written in PyTorch, for a side-by-side speed comparison.

Same networks (separate actor and critic: observation embedding 32, action embedding 8, LSTM 64, heads
128x128, small output layers), same batch (16 episodes x 200 steps, pendulum-shaped: 2 observations, 1
action), same update (targets from target networks over T+1 steps, masked critic MSE, the actor's loss
through a constant copy of the critic's head on the critic's detached history features, so no gradient of
it reaches the critic; gradient clipping, Adam on both, soft target updates).

Two schedules, as hippo has:
- serial: every operation in turn on one Python thread, with --threads intra-op threads;
- overlap (--overlap): the critic's half (the target policy's head, the target critic, critic loss, its
  backward and Adam step, its target update) on the calling thread and the actor's half (the target
  policy's trunk, its own forward, loss, backward and Adam step) on one `threading.Thread` started for
  the update, with half the intra-op threads each (`torch.set_num_threads` before either starts);
  PyTorch's eager ops and autograd release the GIL, so the halves run at once. As in hippo, the actor's
  half runs the target policy's trunk and hands its features to the critic's half, which applies the
  target policy's head to them; the critic's half hands its history features to the actor's half (each
  through a `Handoff`: an event and a slot).

Usage: python scripts/bench_learner_torch.py [--batch 16] [--steps 200] [--updates 50] [--threads 2] [--overlap]
(scripts/bench_learner.sh runs this with the project's Python environment beside `hippo bench-learner`, in rounds.)
"""
import argparse
import copy
import platform
import threading
import time

import torch
import torch.nn as nn


class Trunk(nn.Module):
    def __init__(self, obs_dim, act_dim):
        super().__init__()
        self.obs_embed = nn.Linear(obs_dim, 32)
        self.act_embed = nn.Linear(act_dim, 8)
        self.core = nn.LSTM(40, 64, batch_first=True)

    def forward(self, obs, prev):
        x = torch.cat([torch.relu(self.obs_embed(obs)), torch.relu(self.act_embed(prev))], dim=2)
        return self.core(x)[0]


def head(inp, out):
    last = nn.Linear(128, out)
    nn.init.uniform_(last.weight, -3e-3, 3e-3)
    nn.init.uniform_(last.bias, -3e-3, 3e-3)
    return nn.Sequential(nn.Linear(inp, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), last)


class Actor(nn.Module):
    def __init__(self, obs_dim, act_dim):
        super().__init__()
        self.trunk = Trunk(obs_dim, act_dim)
        self.head = head(64, act_dim)

    def forward(self, obs, prev):
        return torch.tanh(self.head(self.trunk(obs, prev)))


class Critic(nn.Module):
    def __init__(self, obs_dim, act_dim):
        super().__init__()
        self.trunk = Trunk(obs_dim, act_dim)
        self.head = head(64 + act_dim, 1)

    def q(self, h, a):
        return self.head(torch.cat([h, a], dim=2)).squeeze(2)


class FrozenHead:
    """A constant copy of a critic head's weights (hippo's `Critic::frozen_head`): the actor's loss reads
    it, so the critic may take its Adam step meanwhile and no gradient reaches the critic."""

    def __init__(self, head):
        self.layers = [(m.weight.detach().clone(), m.bias.detach().clone()) for m in head if isinstance(m, nn.Linear)]

    def q(self, h, a):
        z = torch.cat([h, a], dim=2)
        for k, (w, b) in enumerate(self.layers):
            z = torch.nn.functional.linear(z, w, b)
            if k + 1 < len(self.layers):
                z = torch.relu(z)
        return z.squeeze(2)


class Handoff:
    """One value passed from one half of the update to the other."""

    def __init__(self):
        self._ready = threading.Event()
        self._value = None

    def put(self, value):
        self._value = value
        self._ready.set()

    def get(self):
        self._ready.wait()
        return self._value


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--updates", type=int, default=50)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--overlap", action="store_true", help="the critic's and the actor's halves on two threads")
    args = p.parse_args()
    # With the halves side by side each gets half the intra-op threads; a thread started later inherits
    # the setting.
    torch.set_num_threads(max(1, args.threads // 2) if args.overlap else args.threads)
    torch.manual_seed(0)
    n, t = args.batch, args.steps
    actor, critic = Actor(2, 1), Critic(2, 1)
    target_actor, target_critic = copy.deepcopy(actor), copy.deepcopy(critic)
    for m in (target_actor, target_critic):
        m.requires_grad_(False)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=3e-4)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=3e-4)
    episodes = 64
    data_obs = torch.rand(episodes, t + 1, 2) * 2 - 1
    data_act = torch.rand(episodes, t, 1) * 2 - 1
    data_rew = torch.rand(episodes, t) * 2 - 1
    gamma, tau = 0.99, 0.005
    # Per half: forward, backward, optimizer seconds (summed over both halves, as hippo reports them).
    phases = [0.0, 0.0, 0.0]
    lock = threading.Lock()

    def soft_update(target, source):
        with torch.no_grad():
            for pt, ps in zip(target.parameters(), source.parameters()):
                pt.lerp_(ps, tau)

    def add(times):
        with lock:
            for k, v in enumerate(times):
                phases[k] += v

    def target_pass(obs, prev, nexts):
        t0 = time.perf_counter()
        with torch.no_grad():
            nexts.put(target_actor.trunk(obs, prev))
        add((time.perf_counter() - t0, 0.0, 0.0))

    def critic_half(obs, prev, act, rew, mask, not_done, features, nexts):
        t0 = time.perf_counter()
        h = critic.trunk(obs[:, :t], prev[:, :t])
        features.put(h.detach())
        next_features = nexts.get()
        with torch.no_grad():
            a_next = torch.tanh(target_actor.head(next_features))
            q_next = target_critic.q(target_critic.trunk(obs, prev), a_next)[:, 1:]
            y = rew + gamma * not_done * q_next
        q = critic.q(h, act)
        loss = (((q - y) ** 2) * mask).sum() / mask.sum()
        t1 = time.perf_counter()
        critic_opt.zero_grad()
        loss.backward()
        t2 = time.perf_counter()
        nn.utils.clip_grad_norm_(critic.parameters(), 10.0)
        critic_opt.step()
        soft_update(target_critic, critic)
        add((t1 - t0, t2 - t1, time.perf_counter() - t2))

    def actor_half(obs, prev, mask, frozen, features, nexts=None):
        if nexts is not None:
            target_pass(obs, prev, nexts)
        t0 = time.perf_counter()
        a_pi = actor(obs[:, :t], prev[:, :t])
        h = features.get()
        loss = -(frozen.q(h, a_pi) * mask).sum() / mask.sum()
        t1 = time.perf_counter()
        actor_opt.zero_grad()
        loss.backward()
        t2 = time.perf_counter()
        nn.utils.clip_grad_norm_(actor.parameters(), 10.0)
        actor_opt.step()
        add((t1 - t0, t2 - t1, time.perf_counter() - t2))

    def update():
        idx = torch.randint(0, episodes, (n,))
        obs, act, rew = data_obs[idx], data_act[idx], data_rew[idx]
        prev = torch.cat([torch.zeros(n, 1, 1), act], dim=1)
        mask = torch.ones(n, t)
        not_done = torch.ones(n, t)
        frozen = FrozenHead(critic.head)
        features, nexts = Handoff(), Handoff()
        if not args.overlap:
            target_pass(obs, prev, nexts)
            critic_half(obs, prev, act, rew, mask, not_done, features, nexts)
            actor_half(obs, prev, mask, frozen, features)
        else:
            actor_thread = threading.Thread(target=actor_half, args=(obs, prev, mask, frozen, features, nexts))
            actor_thread.start()
            critic_half(obs, prev, act, rew, mask, not_done, features, nexts)
            actor_thread.join()
        # The actor's target moves after both halves: the critic's half reads it.
        soft_update(target_actor, actor)

    for _ in range(5):
        update()
    phases[:] = [0.0, 0.0, 0.0]
    start = time.perf_counter()
    for _ in range(args.updates):
        update()
    total = time.perf_counter() - start
    u = args.updates
    how = "critic and actor halves on two threads" if args.overlap else "one half after the other"
    print(f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}")
    print(f"pytorch learner update, batch {n} episodes x {t} steps, {args.threads} threads, {how}")
    print(f"updates/s: {u / total:.1f}")
    print(
        f"per update (ms): forward {1e3 * phases[0] / u:.2f}, backward {1e3 * phases[1] / u:.2f}, "
        f"optimizer {1e3 * phases[2] / u:.2f} (summed over both halves), wall total {1e3 * total / u:.2f}"
    )


if __name__ == "__main__":
    main()
