"""A TorchRL rollout of swarmpilot: ``PettingZooWrapper`` over ``parallel_env`` (flat
infos, ``nested_info=False``), its specs checked, random actions, the episode
metrics read from the tensordict.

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
