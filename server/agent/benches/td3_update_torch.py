"""PyTorch CPU reference for benches/td3_update.rs: the same TD3 update, timed the same way.

Spinning Up's TD3 structure (MLPActorCritic, one Adam over both critics, frozen critics during
the policy step, Polyak loop), on one thread with denormals flushed, Adam(fused=True) where this
PyTorch has a fused CPU Adam. Prints one JSON line with the results.

Run: .venv-torch/bin/python server/agent/benches/td3_update_torch.py --updates 2000
"""

import argparse
import copy
import itertools
import json
import statistics
import time

import numpy as np
import torch
from torch import nn

p = argparse.ArgumentParser()
p.add_argument("--updates", type=int, default=2000)
p.add_argument("--warmup", type=int, default=200)
p.add_argument("--obs", type=int, default=27)
p.add_argument("--act", type=int, default=8)
p.add_argument("--batch", type=int, default=100)
p.add_argument("--buffer", type=int, default=100_000)
p.add_argument("--inference", type=int, default=5000)
p.add_argument("--seed", type=int, default=0)
args = p.parse_args()

torch.set_num_threads(1)
flushed = torch.set_flush_denormal(True)
torch.manual_seed(args.seed)
HIDDEN, ACT_LIMIT, GAMMA, POLYAK, LR = [256, 256], 1.0, 0.99, 0.995, 1e-3
TARGET_NOISE, NOISE_CLIP, POLICY_DELAY = 0.2, 0.5, 2


def mlp(sizes, activation, output_activation=nn.Identity):
    layers = []
    for j in range(len(sizes) - 1):
        act = activation if j < len(sizes) - 2 else output_activation
        layers += [nn.Linear(sizes[j], sizes[j + 1]), act()]
    return nn.Sequential(*layers)


class Actor(nn.Module):
    def __init__(self, o, a):
        super().__init__()
        self.pi = mlp([o] + HIDDEN + [a], nn.ReLU, nn.Tanh)

    def forward(self, obs):
        return ACT_LIMIT * self.pi(obs)


class QFunction(nn.Module):
    def __init__(self, o, a):
        super().__init__()
        self.q = mlp([o + a] + HIDDEN + [1], nn.ReLU)

    def forward(self, obs, act):
        return torch.squeeze(self.q(torch.cat([obs, act], dim=-1)), -1)


class ActorCritic(nn.Module):
    def __init__(self, o, a):
        super().__init__()
        self.pi, self.q1, self.q2 = Actor(o, a), QFunction(o, a), QFunction(o, a)

    def act(self, obs):
        with torch.no_grad():
            return self.pi(obs).numpy()


ac = ActorCritic(args.obs, args.act)
ac_targ = copy.deepcopy(ac)
for prm in ac_targ.parameters():
    prm.requires_grad = False
q_params = list(itertools.chain(ac.q1.parameters(), ac.q2.parameters()))
try:
    pi_opt = torch.optim.Adam(ac.pi.parameters(), lr=LR, fused=True)
    q_opt = torch.optim.Adam(q_params, lr=LR, fused=True)
    fused = True
except (RuntimeError, TypeError):
    pi_opt = torch.optim.Adam(ac.pi.parameters(), lr=LR)
    q_opt = torch.optim.Adam(q_params, lr=LR)
    fused = False

# Replay buffer of random transitions, as in the Rust bench.
n = args.buffer
buf = {
    "obs": torch.randn(n, args.obs),
    "act": torch.rand(n, args.act) * 2 - 1,
    "rew": torch.randn(n),
    "obs2": torch.randn(n, args.obs),
    "done": (torch.rand(n) < 0.01).to(torch.float32),
}


def sample():
    idx = torch.randint(0, n, (args.batch,))
    return {k: v[idx] for k, v in buf.items()}


def update(data, timer):
    o, a, r, o2, d = data["obs"], data["act"], data["rew"], data["obs2"], data["done"]
    q_opt.zero_grad()
    q1, q2 = ac.q1(o, a), ac.q2(o, a)
    with torch.no_grad():
        pi_targ = ac_targ.pi(o2)
        eps = torch.clamp(torch.randn_like(pi_targ) * TARGET_NOISE, -NOISE_CLIP, NOISE_CLIP)
        a2 = torch.clamp(pi_targ + eps, -ACT_LIMIT, ACT_LIMIT)
        q_pi_targ = torch.min(ac_targ.q1(o2, a2), ac_targ.q2(o2, a2))
        backup = r + GAMMA * (1 - d) * q_pi_targ
    loss_q = ((q1 - backup) ** 2).mean() + ((q2 - backup) ** 2).mean()
    loss_q.backward()
    q_opt.step()
    if timer % POLICY_DELAY == 0:
        for prm in q_params:
            prm.requires_grad = False
        pi_opt.zero_grad()
        loss_pi = -ac.q1(o, ac.pi(o)).mean()
        loss_pi.backward()
        pi_opt.step()
        for prm in q_params:
            prm.requires_grad = True
        with torch.no_grad():
            for prm, prm_targ in zip(ac.parameters(), ac_targ.parameters()):
                prm_targ.mul_(POLYAK)
                prm_targ.add_((1 - POLYAK) * prm)


for t in range(args.warmup):
    update(sample(), t)
start, cpu0 = time.perf_counter(), time.process_time()
for t in range(args.updates):
    update(sample(), t)
elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu0

# Single-observation policy inference as Spinning Up's get_action calls it.
obs = np.random.default_rng(args.seed).standard_normal(args.obs).astype(np.float32)
lat = []
for _ in range(args.inference):
    t0 = time.perf_counter()
    ac.act(torch.as_tensor(obs, dtype=torch.float32))
    lat.append(time.perf_counter() - t0)

print(json.dumps({
    "updates_per_s": args.updates / elapsed,
    "updates_per_cpu_s": args.updates / cpu,
    "act_median_us": statistics.median(lat) * 1e6,
    "torch": torch.__version__,
    "fused_adam": fused,
    "flush_denormal": flushed,
}))
