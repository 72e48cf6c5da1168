"""The PPO update of swarmpilot's default networks in PyTorch, for a
side-by-side comparison with `swarmpilot bench update` (same shapes, same
losses, same optimiser; synthetic inputs of the right structure).

Usage: python scripts/bench_torch.py [--batch 4096] [--reps 10] [--threads 1]
Prints one JSON line with us_per_sample (median) like the Rust benchmark.

The actor is eq. (16)-(20) as in runtime/src/actor.rs: two GCN encoders
(query, key) over a 5-node ego graph, scaled dot-product attention of the
ego row, the 8-value message, a 4-wide group embedding, an MLP 58-64-64-2;
the loss is PPO's clipped surrogate, the Gaussian entropy and the
advantage-weighted contrastive loss on the latent. The critic is eq.
(28)-(33) as in trainer/src/model/critic.rs: V_base MLP on the global
state, phi MLP per agent pooled per group with index_add, residual
refinement, attention over groups, f_grp MLP and a sigmoid gate; clipped
value loss. Adam, gradient-norm clipping at 10.
"""

import argparse
import json
import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

OBS, NODES, FEAT, GH, GO, EMB, GMAX, H = 46, 5, 5, 16, 16, 4, 4, 64
NU = 3  # agents per env (3x8)
STATE = 6 * NU + 3 * 8 + 1


class Actor(nn.Module):
    def __init__(self):
        super().__init__()
        self.q1, self.q2 = nn.Linear(FEAT, GH), nn.Linear(GH, GO)
        self.k1, self.k2 = nn.Linear(FEAT, GH), nn.Linear(GH, GO)
        self.emb = nn.Parameter(torch.randn(GMAX, EMB))
        self.l1, self.l2 = nn.Linear(OBS + 8 + EMB, H), nn.Linear(H, H)
        self.head = nn.Linear(H, 2)
        self.log_std = nn.Parameter(torch.full((2,), -0.5))

    def forward(self, obs, x, a_hat, present, neigh, groups):
        b = obs.shape[0]
        ax = a_hat @ x
        hq = F.relu(self.q1(ax)) * present
        hk = F.relu(self.k1(ax)) * present
        q0 = self.q2(a_hat[:, 0:1] @ hq).squeeze(1)
        k = self.k2(a_hat @ hk)
        scores = (k @ q0.unsqueeze(2)).squeeze(2) / math.sqrt(GO)
        scores = torch.where(neigh > 0.5, scores, torch.full_like(scores, -1e30))
        alpha = torch.softmax(scores, -1) * neigh
        msg = (x[:, 1:, 1:3] * alpha[:, 1:, None]).reshape(b, 8)
        z = self.emb[groups]
        h = F.relu(self.l2(F.relu(self.l1(torch.cat([obs, msg, z], 1)))))
        return self.head(h), h


def mlp2(i, out=None):
    layers = [nn.Linear(i, H), nn.ReLU(), nn.Linear(H, H), nn.ReLU()]
    if out:
        layers.append(nn.Linear(H, out))
    return nn.Sequential(*layers)


class Critic(nn.Module):
    def __init__(self):
        super().__init__()
        self.base, self.phi = mlp2(STATE, 1), mlp2(OBS)
        self.refine, self.f_grp = nn.Linear(H, H), mlp2(H, 1)
        self.gate = nn.Linear(STATE, 1)

    def forward(self, state, obs, segment, inv_count, present, inv_groups):
        m = state.shape[0]
        phi = self.phi(obs)
        g = torch.zeros(m * GMAX, H).index_add(0, segment, phi).reshape(m, GMAX, H) * inv_count
        g = g + self.refine(g)
        s = g @ g.transpose(1, 2) / math.sqrt(H)
        mask = present[:, None, :].expand(m, GMAX, GMAX) > 0.5
        s = torch.where(mask, s, torch.full_like(s, -1e30))
        hk = (torch.softmax(s, -1) @ g) * present[:, :, None]
        hg = hk.sum(1) * inv_groups
        return self.base(state).squeeze(1) + torch.sigmoid(self.gate(state)).squeeze(1) * self.f_grp(hg).squeeze(1)


def contrastive(latent, pos, neg, diag, inv_pos, inv_neg, w, chi=0.5):
    m, n = pos.shape[0], pos.shape[1]
    z = latent.reshape(m, n, -1)
    zn = z / z.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    sim = zn @ zn.transpose(1, 2) / chi
    off = sim - diag * 1e30
    lse = torch.logsumexp(off, -1, keepdim=True)
    logp = sim - lse
    lpos = (-logp * pos).sum(-1) * inv_pos
    lneg = (-torch.log((1 - logp.exp()).clamp(1e-6, 1.0)) * neg).sum(-1) * inv_neg
    return ((lpos + lneg) * w).mean()


def inputs(b):
    g = torch.Generator().manual_seed(0)
    m = b // NU
    b = m * NU
    obs = torch.rand(b, OBS, generator=g) * 2 - 1
    x = torch.rand(b, NODES, FEAT, generator=g) * 2 - 1
    present = (torch.rand(b, NODES, generator=g) > 0.3).float()
    present[:, 0] = 1
    adj = present[:, :, None] * present[:, None, :]
    deg = adj.sum(-1)
    a_hat = adj / torch.sqrt(deg[:, :, None] * deg[:, None, :]).clamp_min(1e-6)
    neigh = present.clone()
    neigh[:, 0] = 0
    labels = torch.randint(0, 2, (m, NU), generator=g)
    groups = labels.reshape(-1)
    segment = (torch.arange(m)[:, None] * GMAX + labels).reshape(-1)
    count = torch.zeros(m * GMAX).index_add(0, segment, torch.ones(b)).reshape(m, GMAX)
    inv_count = torch.where(count > 0, 1 / count.clamp_min(1), torch.zeros_like(count))[:, :, None]
    pres_g = (count > 0).float()
    inv_groups = 1 / pres_g.sum(1, keepdim=True)
    same = (labels[:, :, None] == labels[:, None, :]).float()
    diag = torch.eye(NU).expand(m, NU, NU)
    pos, neg = same - diag, 1 - same
    inv_pos = torch.where(pos.sum(-1) > 0, 1 / pos.sum(-1).clamp_min(1), torch.zeros(m, NU))
    inv_neg = torch.where(neg.sum(-1) > 0, 1 / neg.sum(-1).clamp_min(1), torch.zeros(m, NU))
    return dict(
        obs=obs, x=x, a_hat=a_hat, present=present[:, :, None], neigh=neigh, groups=groups,
        actions=torch.randn(b, 2, generator=g), old_lp=torch.randn(b, generator=g) - 2,
        adv=torch.randn(b, generator=g), w=torch.rand(m, NU, generator=g) * 2,
        pos=pos, neg=neg, diag=diag, inv_pos=inv_pos, inv_neg=inv_neg,
        state=torch.rand(m, STATE, generator=g) * 2 - 1, segment=segment, inv_count=inv_count,
        pres_g=pres_g, inv_groups=inv_groups, ret=torch.randn(m, generator=g), old_v=torch.randn(m, generator=g),
    ), b


def update(actor, critic, oa, oc, d):
    mean, latent = actor(d["obs"], d["x"], d["a_hat"], d["present"], d["neigh"], d["groups"])
    std = actor.log_std.exp()
    lp = (-0.5 * ((d["actions"] - mean) / std) ** 2 - actor.log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    ratio = (lp - d["old_lp"]).exp()
    pg = -torch.min(ratio * d["adv"], ratio.clamp(0.8, 1.2) * d["adv"]).mean()
    ent = (actor.log_std + 0.5 * (1 + math.log(2 * math.pi))).sum()
    c = contrastive(latent, d["pos"], d["neg"], d["diag"], d["inv_pos"], d["inv_neg"], d["w"])
    loss = pg - 0.01 * ent + 0.2 * c
    oa.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(actor.parameters(), 10.0)
    oa.step()
    v = critic(d["state"], d["obs"], d["segment"], d["inv_count"], d["pres_g"], d["inv_groups"])
    vc = d["old_v"] + (v - d["old_v"]).clamp(-0.2, 0.2)
    vl = torch.max((v - d["ret"]) ** 2, (vc - d["ret"]) ** 2).mean()
    oc.zero_grad()
    vl.backward()
    nn.utils.clip_grad_norm_(critic.parameters(), 10.0)
    oc.step()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--reps", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    actor, critic = Actor(), Critic()
    oa = torch.optim.Adam(actor.parameters(), lr=3e-4, eps=1e-5)
    oc = torch.optim.Adam(critic.parameters(), lr=3e-4, eps=1e-5)
    d, b = inputs(a.batch)
    update(actor, critic, oa, oc, d)
    times = []
    for _ in range(a.reps):
        t0 = time.perf_counter()
        update(actor, critic, oa, oc, d)
        times.append(time.perf_counter() - t0)
    times.sort()
    med = times[len(times) // 2]
    print(json.dumps({
        "bench": "update-torch", "torch": torch.__version__, "batch": b, "reps": a.reps,
        "threads": a.threads, "seconds_median": med, "us_per_sample": med * 1e6 / b,
        "best_us_per_sample": times[0] * 1e6 / b,
    }))


if __name__ == "__main__":
    main()
