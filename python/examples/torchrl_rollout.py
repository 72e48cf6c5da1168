"""TorchRL rollouts of swarmpilot: ``PettingZooWrapper`` over ``parallel_env`` (flat
infos, ``nested_info=False``), then ``swarmpilot.torchrl.SwarmpilotEnv`` (32 envs
vectorised in Rust); each with its specs checked, random actions and the episode
metrics read from the tensordict, the vectorised one step by step against
``BatchedEnv``.

    python python/examples/torchrl_rollout.py
"""

import json

import torch
from torchrl.envs import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

import swarmpilot

env = PettingZooWrapper(
    env=swarmpilot.parallel_env("3x8", seed=0, nested_info=False),
    return_state=True,
    group_map={"uav": [f"uav_{j}" for j in range(3)]},
    categorical_actions=False,
    seed=0,
)
check_env_specs(env)
torch.manual_seed(0)
td = env.rollout(400, break_when_any_done=False)  # five 80-step episodes
info = td["next", "uav", "info"]
ended = info["ep_done"][:, 0] > 0
print(json.dumps({
    "example": "torchrl_rollout",
    "steps": td.batch_size[0],
    "episodes_ended": int(ended.sum()),
    "coverage": float(info["ep_coverage_rate"][:, 0][ended].mean()),
    "delay_s": float(info["ep_mean_inspection_delay_s"][:, 0][ended].mean()),
    "state_shape": list(td["state"].shape),
}))
assert int(ended.sum()) == 5, "five episodes end in 400 steps"

# The same env vectorised in Rust: one TorchRL env of batch_size [32], as
# collectors and BenchMARL (swarmpilot.benchmarl) take it, checked against
# BatchedEnv stepped by hand with the same actions.
import time  # noqa: E402

import numpy as np  # noqa: E402

from swarmpilot.torchrl import SwarmpilotEnv  # noqa: E402

venv = SwarmpilotEnv("3x8", num_envs=32, seed=0)
check_env_specs(venv)
t0 = time.perf_counter()
vtd = venv.rollout(400, break_when_any_done=False)
rate = 32 * 400 / (time.perf_counter() - t0)
ref = swarmpilot.BatchedEnv("3x8", num_envs=32, seed=0, autoreset=False, fault_claims=True)
obs, actions = ref.reset(), vtd["uav", "action"].numpy()
for t in range(400):
    assert np.array_equal(obs, vtd["uav", "observation"][:, t].numpy()), f"observation at step {t}"
    obs, rew, _, _, fin = ref.step(actions[:, t])
    assert np.array_equal(rew, vtd["next", "uav", "reward"][:, t, 0, 0].numpy()), f"reward at step {t}"
    for e in fin["env"]:
        ref.reset_env(int(e))
    obs = ref.observations()
vinfo = vtd["next", "uav", "info"]
vended = vinfo["ep_done"][..., 0] > 0
print(json.dumps({
    "example": "torchrl_vectorised",
    "batch_size": list(venv.batch_size),
    "env_steps_per_s": round(rate),
    "episodes_ended": int(vended.sum()),
    "coverage": float(vinfo["ep_coverage_rate"][..., 0][vended].mean()),
    "matches_batched_env": True,
}))
# An episode lasts at most 80 steps (random flights may end one sooner).
assert int(vended.sum()) >= 32 * 5, "every env ends at least five episodes in 400 steps"
