"""Throughput of swarmpilot's batched env stepped from Python, random actions.

Usage: python batched_env.py NUM_ENVS N_STEPS [SCENARIO] [THREADS] [--json]

The loop of the usual VMAS benchmark (``vmas.make_env(...)`` then
``env.step(env.get_random_actions())`` N_STEPS times): actions are drawn with NumPy
inside the timed loop, every env auto-resets when its episode ends, and every step
returns all observations, rewards and flags as NumPy arrays. Prints env-steps/s,
agent-steps/s and both per CPU second (with ``--json``, as one JSON object).
"""
import json
import sys
import time

import numpy as np

import swarmpilot

as_json = "--json" in sys.argv[1:]
sys.argv = [a for a in sys.argv if a != "--json"]
num_envs = int(sys.argv[1])
n_steps = int(sys.argv[2])
scenario = sys.argv[3] if len(sys.argv) > 3 else "5x12"
threads = int(sys.argv[4]) if len(sys.argv) > 4 else 1

env = swarmpilot.BatchedEnv(scenario, num_envs=num_envs, seed=0, threads=threads, action="paper")
n_agents = env.num_agents
rng = np.random.default_rng(0)
low = np.asarray(swarmpilot.ACTION_LOW, dtype=np.float32)
high = np.asarray(swarmpilot.ACTION_HIGH, dtype=np.float32)
shape = (num_envs, n_agents, swarmpilot.ACTION_DIM)


def random_actions():
    return rng.uniform(low, high, size=shape).astype(np.float32)


for _ in range(5):  # warm-up
    env.step(random_actions())

t0 = time.perf_counter()
c0 = time.process_time()
for _ in range(n_steps):
    obs, rew, term, trunc, finished = env.step(random_actions())
dt = time.perf_counter() - t0
cpu = time.process_time() - c0
sps = num_envs * n_steps / dt
if as_json:
    report = {
        "bench": "python", "scenario": scenario, "n_agents": n_agents, "num_envs": num_envs,
        "steps": n_steps, "threads": threads, "wall_s": dt, "cpu_s": cpu,
        "env_steps_per_s": sps, "agent_steps_per_s": sps * n_agents, "obs_dim": int(obs.shape[-1]),
    }
    print(json.dumps(report))
    sys.exit(0)
print(
    f"swarmpilot {scenario} n_agents={n_agents} num_envs={num_envs} steps={n_steps} "
    f"threads={threads} wall={dt:.3f}s env_steps/s={sps:,.0f} "
    f"agent_steps/s={sps * n_agents:,.0f} cpu={cpu:.3f}s "
    f"env_steps/cpu_s={num_envs * n_steps / cpu:,.0f} "
    f"agent_steps/cpu_s={num_envs * n_steps * n_agents / cpu:,.0f} obs_dim={obs.shape[-1]}"
)
