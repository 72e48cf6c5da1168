"""A peer MAPPO on swarmpilot's factory env, in PyTorch: the cross-check of our trainer.

The whole algorithm on one page, in the style of CleanRL's ppo_continuous_action.py,
with the hyperparameters of the MAPPO paper's reference implementation
(Yu et al. 2022, github.com/marlbenchmark/on-policy, its MPE defaults): a shared actor
(2×64 ReLU MLP, input LayerNorm, diagonal Gaussian with a learned state-independent
log-std starting at 0), a centralised critic on the env's global state (same shape),
GAE, the clipped surrogate, clipped and Huber value loss on ValueNorm-normalised
targets, 10 epochs of one minibatch per iteration, Adam at 7e-4, γ 0.99, λ 0.95,
entropy 0.01, gradient norm 10.

Nothing here is swarmpilot's trainer: only the env (``swarmpilot.BatchedEnv``, the
same simulator, auto-reset, the same seeding, and the same observation: fault claims
on, as ``swarmpilot train`` has them) and the map from the Gaussian's sample
to the paper's action (``swarmpilot.velocity_action``, the runtime's velocity head:
the sample is a velocity, heading atan2, speed tanh |u|), so both trainers act
through the same parameterisation. The reward is the team reward of eq. (10), one
per env: the critic values the env's state and every UAV's advantage is its env's.
An episode that hits the time limit is treated as ended (the state holds the elapsed
time), as CleanRL does.

Writes OUT/metrics.jsonl (one line per iteration, the keys of swarmpilot's
metrics.jsonl: env_steps, episodes, reward, coverage, delay, energy, approx_kl,
clip_fraction, explained_variance, steps_per_s, ...), OUT/actor.pt and
OUT/result.json: the final policy's mean action on the evaluation episodes
(episode k of ChaCha8(eval_seed), stream k: the episodes of
``swarmpilot eval --seed eval_seed``).

Usage: python scripts/peer_mappo.py --scenario 3x8 --seed 0 --total-env-steps 640000 --out DIR
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn

import swarmpilot


@dataclass
class Args:
    scenario: str = "3x8"
    """built-in scenario name or scenario file"""
    seed: int = 0
    """seed of the networks and of the training episodes"""
    total_env_steps: int = 640_000
    """training budget in env steps (each steps every UAV of one env)"""
    num_envs: int = 32
    """envs stepped side by side"""
    num_steps: int = 80
    """steps per env per rollout (one iteration = num_envs · num_steps env steps)"""
    learning_rate: float = 7e-4
    """Adam step size of actor and critic (on-policy MAPPO: lr = critic_lr = 7e-4)"""
    adam_eps: float = 1e-5
    """Adam epsilon"""
    gamma: float = 0.99
    """discount"""
    gae_lambda: float = 0.95
    """GAE λ"""
    update_epochs: int = 10
    """epochs over each rollout (on-policy MAPPO's MPE ppo_epoch)"""
    num_minibatches: int = 1
    """minibatches per epoch (on-policy MAPPO's num_mini_batch)"""
    clip_coef: float = 0.2
    """PPO ratio clip, and the value clip"""
    ent_coef: float = 0.01
    """entropy bonus"""
    vf_coef: float = 1.0
    """value-loss weight (on-policy MAPPO: value_loss_coef 1)"""
    huber_delta: float = 10.0
    """Huber loss threshold of the value loss"""
    max_grad_norm: float = 10.0
    """gradient clipping"""
    hidden: int = 64
    """width of both hidden layers"""
    norm_adv: bool = True
    """normalise advantages per minibatch"""
    fault_claims: bool = True
    """the observation our trainer's policies read (swarmpilot train's default):
    faults a neighbour is closer to come last, masked -1 (local-greedy's split rule);
    false: the paper's layout"""
    eval_episodes: int = 100
    """final evaluation episodes (the policy's mean action)"""
    eval_seed: int = 1_000_000
    """seed of the evaluation episodes"""
    threads: int = 1
    """torch threads and env worker threads"""
    out: str = "runs/peer"
    """output directory"""


def layer(i, o, gain=np.sqrt(2)):
    lin = nn.Linear(i, o)
    nn.init.orthogonal_(lin.weight, gain)
    nn.init.constant_(lin.bias, 0.0)
    return lin


def mlp(inp, hidden, out, out_gain):
    return nn.Sequential(
        nn.LayerNorm(inp),
        layer(inp, hidden),
        nn.ReLU(),
        layer(hidden, hidden),
        nn.ReLU(),
        layer(hidden, out, out_gain),
    )


class ValueNorm:
    """Running mean and variance of the value targets (on-policy MAPPO's ValueNorm,
    debiased exponential moving averages with β = 0.99999)."""

    def __init__(self, beta=0.99999, eps=1e-5):
        self.beta, self.eps = beta, eps
        self.mean = self.mean_sq = self.debias = 0.0

    def update(self, x: torch.Tensor):
        b = self.beta
        self.mean = b * self.mean + (1 - b) * x.mean().item()
        self.mean_sq = b * self.mean_sq + (1 - b) * (x**2).mean().item()
        self.debias = b * self.debias + (1 - b)

    def stats(self):
        d = max(self.debias, self.eps)
        mean, mean_sq = self.mean / d, self.mean_sq / d
        return mean, max(mean_sq - mean**2, 1e-2) ** 0.5

    def normalize(self, x):
        m, s = self.stats()
        return (x - m) / s

    def denormalize(self, x):
        m, s = self.stats()
        return x * s + m


class Agent(nn.Module):
    def __init__(self, obs_dim, state_dim, hidden):
        super().__init__()
        self.actor_mean = mlp(obs_dim, hidden, swarmpilot.ACTION_DIM, 0.01)
        self.actor_logstd = nn.Parameter(torch.zeros(swarmpilot.ACTION_DIM))
        self.critic = mlp(state_dim, hidden, 1, 1.0)

    def value(self, state):
        return self.critic(state).squeeze(-1)

    def dist(self, obs):
        mean = self.actor_mean(obs)
        return torch.distributions.Normal(mean, self.actor_logstd.exp().expand_as(mean))


def evaluate(agent, args):
    """The policy's mean action on episodes 0..eval_episodes−1 of eval_seed."""
    env = swarmpilot.BatchedEnv(
        args.scenario, num_envs=args.eval_episodes, seed=args.eval_seed, autoreset=False,
        action="paper", fault_claims=args.fault_claims,
    )
    obs = env.reset(args.eval_seed)
    metrics = {m: np.full(args.eval_episodes, np.nan) for m in swarmpilot.METRICS}
    with torch.no_grad():
        for _ in range(env.max_steps):
            u = agent.actor_mean(torch.from_numpy(obs)).numpy()
            obs, _, _, _, fin = env.step(swarmpilot.velocity_action(u))
            for m in swarmpilot.METRICS:
                metrics[m][fin["env"]] = fin[m]
            if not any(env.is_running(e) for e in range(env.num_envs)):
                break
    return {m: {"mean": float(np.nanmean(v)), "per_episode": v.tolist()} for m, v in metrics.items()}


def main(args: Args):
    os.makedirs(args.out, exist_ok=True)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    # The paper's actions: the policy's velocity head (swarmpilot.velocity_action)
    # writes (σ¹, σ²), as the trainer's does.
    env = swarmpilot.BatchedEnv(
        args.scenario, num_envs=args.num_envs, seed=args.seed, threads=args.threads, action="paper",
        fault_claims=args.fault_claims,
    )
    E, N, T = env.num_envs, env.num_agents, args.num_steps
    agent = Agent(env.obs_dim, env.state_dim, args.hidden)
    opt = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=args.adam_eps)
    vnorm = ValueNorm()

    obs_b = torch.zeros((T, E, N, env.obs_dim))
    state_b = torch.zeros((T, E, env.state_dim))
    u_b = torch.zeros((T, E, N, swarmpilot.ACTION_DIM))
    logp_b = torch.zeros((T, E, N))
    rew_b = torch.zeros((T, E))
    done_b = torch.zeros((T, E))
    val_b = torch.zeros((T, E))

    obs = torch.from_numpy(env.reset(args.seed))
    state = torch.from_numpy(env.state())
    done = torch.zeros(E)
    env_steps = episodes = iteration = 0
    t0 = time.perf_counter()
    log = open(os.path.join(args.out, "metrics.jsonl"), "w")
    while env_steps < args.total_env_steps:
        iteration += 1
        finished = {m: [] for m in swarmpilot.METRICS}
        for t in range(T):
            obs_b[t], state_b[t], done_b[t] = obs, state, done
            with torch.no_grad():
                d = agent.dist(obs)
                u = d.sample()
                logp_b[t] = d.log_prob(u).sum(-1)
                val_b[t] = vnorm.denormalize(agent.value(state))
            u_b[t] = u
            o, r, term, trunc, fin = env.step(swarmpilot.velocity_action(u.numpy()))
            rew_b[t] = torch.from_numpy(r)
            obs, state = torch.from_numpy(o), torch.from_numpy(env.state())
            done = torch.from_numpy((term | trunc).astype(np.float32))
            for m in swarmpilot.METRICS:
                finished[m].extend(fin[m].tolist())
            env_steps += E
        episodes += len(finished["episode_return"])
        # GAE over the env's team reward; done_b[t] says obs_b[t] began an episode.
        with torch.no_grad():
            next_val = vnorm.denormalize(agent.value(state))
            adv = torch.zeros((T, E))
            last = torch.zeros(E)
            for t in reversed(range(T)):
                nonterm = 1.0 - (done if t == T - 1 else done_b[t + 1])
                nv = next_val if t == T - 1 else val_b[t + 1]
                delta = rew_b[t] + args.gamma * nv * nonterm - val_b[t]
                last = delta + args.gamma * args.gae_lambda * nonterm * last
                adv[t] = last
            ret = adv + val_b
        vnorm.update(ret.reshape(-1))
        # Flatten: actor samples per agent, critic samples per env.
        b_obs = obs_b.reshape(T * E, N, -1)
        b_state = state_b.reshape(T * E, -1)
        b_u = u_b.reshape(T * E, N, -1)
        b_logp = logp_b.reshape(T * E, N)
        b_adv = adv.reshape(T * E)
        b_ret_n = vnorm.normalize(ret.reshape(T * E))
        b_val_n = vnorm.normalize(val_b.reshape(T * E))
        idx = np.arange(T * E)
        mb = T * E // args.num_minibatches
        kls, clipfracs, pls, vls, ents = [], [], [], [], []
        for _ in range(args.update_epochs):
            np.random.shuffle(idx)
            for s in range(0, T * E, mb):
                j = idx[s : s + mb]
                d = agent.dist(b_obs[j])
                logp = d.log_prob(b_u[j]).sum(-1)
                ratio = (logp - b_logp[j]).exp()
                a = b_adv[j]
                if args.norm_adv:
                    a = (a - a.mean()) / (a.std() + 1e-8)
                a = a.unsqueeze(-1).expand_as(ratio)
                pg = torch.max(-a * ratio, -a * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)).mean()
                v = agent.value(b_state[j])
                v_clip = b_val_n[j] + (v - b_val_n[j]).clamp(-args.clip_coef, args.clip_coef)
                huber = nn.functional.huber_loss
                vl = torch.max(
                    huber(v, b_ret_n[j], delta=args.huber_delta, reduction="none"),
                    huber(v_clip, b_ret_n[j], delta=args.huber_delta, reduction="none"),
                ).mean()
                ent = d.entropy().sum(-1).mean()
                loss = pg + args.vf_coef * vl - args.ent_coef * ent
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                opt.step()
                with torch.no_grad():
                    lr_ = logp - b_logp[j]
                    kls.append(((lr_.exp() - 1) - lr_).mean().item())
                    clipfracs.append(((ratio - 1).abs() > args.clip_coef).float().mean().item())
                pls.append(pg.item())
                vls.append(vl.item())
                ents.append(ent.item())
        with torch.no_grad():
            y = ret.reshape(-1)
            ev = 1 - torch.var(y - val_b.reshape(-1)) / torch.var(y)
        wall = time.perf_counter() - t0

        def mean(m):
            xs = finished[m]
            return float(np.mean(xs)) if xs else None

        rec = {
            "iteration": iteration,
            "episodes": episodes,
            "env_steps": env_steps,
            "agent_steps": env_steps * N,
            "reward": mean("episode_return"),
            "coverage": mean("coverage_rate"),
            "delay": mean("mean_inspection_delay_s"),
            "energy": mean("energy_j"),
            "iteration_episodes": len(finished["episode_return"]),
            "policy_loss": float(np.mean(pls)),
            "value_loss": float(np.mean(vls)),
            "entropy": float(np.mean(ents)),
            "approx_kl": float(np.mean(kls)),
            "clip_fraction": float(np.mean(clipfracs)),
            "explained_variance": float(ev),
            "steps_per_s": env_steps * N / wall,
            "wall_s": wall,
        }
        log.write(json.dumps(rec) + "\n")
        log.flush()
    log.close()
    torch.save(agent.state_dict(), os.path.join(args.out, "actor.pt"))
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    result = {
        "trainer": "scripts/peer_mappo.py",
        "commit": commit,
        "versions": {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__},
        "cpu": platform.processor() or platform.machine(),
        "args": dataclasses.asdict(args),
        "train": {"iterations": iteration, "episodes": episodes, "env_steps": env_steps, "wall_s": time.perf_counter() - t0},
        "eval_seed": args.eval_seed,
        "eval_episodes": args.eval_episodes,
        "eval": evaluate(agent, args),
    }
    tmp = os.path.join(args.out, "result.json.tmp")
    with open(tmp, "w") as f:
        json.dump(result, f, indent=1)
    os.replace(tmp, os.path.join(args.out, "result.json"))
    e = result["eval"]
    print(
        f"peer mappo {args.scenario} seed {args.seed}: {env_steps} env steps in {result['train']['wall_s']:.0f} s; "
        f"eval coverage {e['coverage_rate']['mean']:.3f}, delay {e['mean_inspection_delay_s']['mean']:.2f} s, "
        f"return {e['episode_return']['mean']:.1f}"
    )


def parse() -> Args:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            p.add_argument(flag, type=lambda s: s.lower() in ("1", "true", "yes"), default=f.default)
        else:
            typ = {"int": int, "float": float, "str": str}[f.type if isinstance(f.type, str) else f.type.__name__]
            p.add_argument(flag, type=typ, default=f.default)
    return Args(**vars(p.parse_args()))


if __name__ == "__main__":
    main(parse())
