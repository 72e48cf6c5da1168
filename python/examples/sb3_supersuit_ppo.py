"""Stable-Baselines3 PPO on swarmpilot through SuperSuit: every UAV a vector-env slot
sharing one policy (parameter sharing), the velocity action.

    python python/examples/sb3_supersuit_ppo.py [AGENT_STEPS] [--check]

Prints one JSON line: the learnt policy's coverage (deterministic, 20 episodes)
beside random actions'; ``--check`` exits 1 unless it learnt past random.
"""

import json
import sys
import time

import supersuit as ss
from stable_baselines3 import PPO
from stable_baselines3.common.utils import set_random_seed

import swarmpilot
from common import coverage, random_coverage

SCENARIO = "3x8"


def main() -> int:
    steps = int(next((a for a in sys.argv[1:] if a.isdigit()), "120000"))
    env = swarmpilot.parallel_env(SCENARIO, seed=0)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    vec = ss.concat_vec_envs_v1(vec, 4, num_cpus=1, base_class="stable_baselines3")
    t0 = time.time()
    # SuperSuit 3.11's ConcatVecEnv has no `seed`, which PPO(seed=...) calls: seed
    # torch and NumPy here instead (the envs are seeded above).
    set_random_seed(0)
    model = PPO("MlpPolicy", vec, n_steps=256, batch_size=768, n_epochs=5, learning_rate=7e-4,
                gamma=0.97, ent_coef=0.0, verbose=0, device="cpu")
    model.learn(total_timesteps=steps)
    wall = time.time() - t0
    learnt = coverage(lambda _a, o: model.predict(o, deterministic=True)[0], SCENARIO, 20, 10_000)
    rand = random_coverage(SCENARIO, 20, 10_000)
    print(json.dumps({"example": "sb3_supersuit_ppo", "scenario": SCENARIO, "agent_steps": steps,
                      "train_s": round(wall, 1), "coverage": learnt, "random_coverage": rand}))
    if "--check" in sys.argv and not learnt > rand:
        print(f"PPO did not learn past random: {learnt:.3f} <= {rand:.3f}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
