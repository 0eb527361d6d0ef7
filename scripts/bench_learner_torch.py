"""The learner update of `hippo bench-learner` written in PyTorch, for a side-by-side speed comparison.

Same networks (separate actor and critic: observation embedding 32, action embedding 8, LSTM 64, heads
128x128, small output layers), same batch (16 episodes x 200 steps, pendulum-shaped: 2 observations, 1
action), same update (targets from target networks over T+1 steps, masked critic MSE, actor loss through
the critic head with detached history features, Adam on both, soft target updates).

Usage: python scripts/bench_learner_torch.py [--batch 16] [--steps 200] [--updates 50] [--threads 2]
(scripts/bench_learner.sh installs PyTorch into target/bench-venv and runs this beside `hippo bench-learner`, in rounds.)
"""
import argparse
import copy
import platform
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


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--updates", type=int, default=50)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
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

    def update():
        idx = torch.randint(0, episodes, (n,))
        obs, act, rew = data_obs[idx], data_act[idx], data_rew[idx]
        prev = torch.cat([torch.zeros(n, 1, 1), act], dim=1)
        mask = torch.ones(n, t)
        not_done = torch.ones(n, t)
        t0 = time.perf_counter()
        with torch.no_grad():
            a_next = target_actor(obs, prev)
            q_next = target_critic.q(target_critic.trunk(obs, prev), a_next)[:, 1:]
            y = rew + gamma * not_done * q_next
        h = critic.trunk(obs[:, :t], prev[:, :t])
        q = critic.q(h, act)
        critic_loss = (((q - y) ** 2) * mask).sum() / mask.sum()
        a_pi = actor(obs[:, :t], prev[:, :t])
        actor_loss = -(critic.q(h.detach(), a_pi) * mask).sum() / mask.sum()
        t1 = time.perf_counter()
        actor_opt.zero_grad()
        actor_loss.backward()
        critic_opt.zero_grad()
        critic_loss.backward()
        t2 = time.perf_counter()
        nn.utils.clip_grad_norm_(actor.parameters(), 10.0)
        nn.utils.clip_grad_norm_(critic.parameters(), 10.0)
        critic_opt.step()
        actor_opt.step()
        with torch.no_grad():
            for tgt, src in ((target_actor, actor), (target_critic, critic)):
                for pt, ps in zip(tgt.parameters(), src.parameters()):
                    pt.lerp_(ps, tau)
        t3 = time.perf_counter()
        return t1 - t0, t2 - t1, t3 - t2

    for _ in range(5):
        update()
    phases = [0.0, 0.0, 0.0]
    start = time.perf_counter()
    for _ in range(args.updates):
        for k, v in enumerate(update()):
            phases[k] += v
    total = time.perf_counter() - start
    u = args.updates
    print(f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}")
    print(f"pytorch learner update, batch {n} episodes x {t} steps, {args.threads} threads")
    print(f"updates/s: {u / total:.1f}")
    print(
        f"per update (ms): forward {1e3 * phases[0] / u:.2f}, backward {1e3 * phases[1] / u:.2f}, "
        f"optimizer {1e3 * phases[2] / u:.2f}, total {1e3 * total / u:.2f}"
    )


if __name__ == "__main__":
    main()
