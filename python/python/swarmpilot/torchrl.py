"""swarmpilot as a vectorised TorchRL environment (TorchRL 0.11).

Import this module only with TorchRL installed (``pip install torchrl``); the rest
of the package does not need it::

    from swarmpilot.torchrl import SwarmpilotEnv
    from torchrl.envs.utils import check_env_specs

    env = SwarmpilotEnv("3x8", num_envs=32, seed=0)   # batch_size [32]
    check_env_specs(env)
    td = env.rollout(80)                               # [32, 80]

``SwarmpilotEnv`` steps ``num_envs`` envs at once in Rust (``swarmpilot.BatchedEnv``),
so TorchRL collectors and BenchMARL (``swarmpilot.benchmarl``) see one env with
``batch_size = [num_envs]``, as they see VMAS, instead of a Python loop over
``num_envs`` single envs. Its keys, for ``n`` envs and ``a`` UAVs:

- ``("uav", "observation")``: ``float32[n, a, 46]``, the runtime's observation;
- ``("uav", "action")``: ``float32[n, a, 2]``, the velocity action ``[-1, 1]^2``
  (``action="paper"``: the paper's ``(sigma1, sigma2)``);
- ``("uav", "reward")``: ``float32[n, a, 1]``, the team reward of eq. (10), the same
  for every UAV;
- ``"state"``: ``float32[n, state_dim]``, the global state for centralised critics;
- ``"done"``, ``"terminated"``, ``"truncated"``: ``bool[n, 1]``, one episode end for
  the whole swarm (all faults inspected or every UAV out of energy: terminated; the
  time limit: truncated);
- ``("uav", "info", "ep_done")`` and ``("uav", "info", "ep_<metric>")`` for each of
  ``swarmpilot.METRICS``: ``float32[n, a]``, 1 and the finished episode's metrics
  at an episode's last step, else 0 (the same layout as ``parallel_env``'s flat
  infos, so ``SwarmpilotClass.log_info`` reads both).

Episodes end per env; TorchRL resets the ended ones (``"_reset"``), each from its
own stream: env ``e`` plays the episodes of ChaCha8(seed), stream ``e``, those the
trainer's ``VecEnv`` env ``e`` plays after ``VecEnv::reset(seed)``.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from . import METRICS, OBS_DIM, BatchedEnv

__all__ = ["GROUP", "SwarmpilotEnv"]

#: The one group every UAV belongs to (shared parameters, as our trainer has them).
GROUP = "uav"

#: The info keys, in order: whether an episode ended, then its metrics.
INFO_KEYS: List[str] = ["ep_done"] + [f"ep_{m}" for m in METRICS]


class SwarmpilotEnv(EnvBase):
    """``num_envs`` swarmpilot envs as one TorchRL env of ``batch_size [num_envs]``.

    ``scenario``, ``seed``, ``action``, ``fault_claims`` and the scenario overrides
    are ``BatchedEnv``'s; ``fault_claims`` defaults to ``True``, the observation our
    trainer's policies read. NaN or infinite actions raise ``ValueError``.
    """

    def __init__(
        self,
        scenario: str = "3x8",
        num_envs: int = 1,
        seed: Optional[int] = 0,
        action: str = "velocity",
        fault_claims: bool = True,
        device: Any = "cpu",
        **scenario_overrides: Any,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, not {num_envs}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self._env = BatchedEnv(
            scenario,
            num_envs=num_envs,
            seed=0 if seed is None else int(seed),
            autoreset=False,
            overrides=scenario_overrides or None,
            action=action,
            fault_claims=fault_claims,
        )
        self._args: Dict[str, Any] = dict(
            scenario=scenario, num_envs=num_envs, seed=seed, action=action,
            fault_claims=fault_claims, **scenario_overrides,
        )
        n, a = num_envs, self._env.num_agents
        self.n_agents = a
        self.group_map = {GROUP: [f"uav_{j}" for j in range(a)]}
        info = Composite(
            {k: Unbounded(shape=(n, a), dtype=torch.float32, device=self.device) for k in INFO_KEYS},
            shape=(n, a),
            device=self.device,
        )
        self.observation_spec = Composite(
            {
                GROUP: Composite(
                    {
                        "observation": Bounded(-1.0, 1.0, shape=(n, a, OBS_DIM), dtype=torch.float32, device=self.device),
                        "info": info,
                    },
                    shape=(n, a),
                    device=self.device,
                ),
                "state": Bounded(-1.0, 1.0, shape=(n, self._env.state_dim), dtype=torch.float32, device=self.device),
            },
            shape=(n,),
            device=self.device,
        )
        low = torch.tensor(self._env.action_low, dtype=torch.float32).expand(n, a, 2)
        high = torch.tensor(self._env.action_high, dtype=torch.float32).expand(n, a, 2)
        self.action_spec = Composite(
            {GROUP: Composite({"action": Bounded(low, high, shape=(n, a, 2), device=self.device)}, shape=(n, a), device=self.device)},
            shape=(n,),
            device=self.device,
        )
        self.reward_spec = Composite(
            {GROUP: Composite({"reward": Unbounded(shape=(n, a, 1), dtype=torch.float32, device=self.device)}, shape=(n, a), device=self.device)},
            shape=(n,),
            device=self.device,
        )
        self.done_spec = Composite(
            {k: Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device) for k in ("done", "terminated", "truncated")},
            shape=(n,),
            device=self.device,
        )

    @property
    def max_steps(self) -> int:
        """The episode length ``T`` (steps)."""
        return int(self._env.max_steps)

    @property
    def scenario_name(self) -> str:
        return self._env.scenario_name

    def __reduce__(self):
        # The env is its arguments (TorchRL's ParallelEnv and spawned workers copy it);
        # like parallel_env, a copy starts afresh.
        return (_rebuild, (self._args, str(self.device)))

    def _tensor(self, x: np.ndarray, dtype=torch.float32) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x), dtype=dtype, device=self.device)

    def _observed(self, obs: np.ndarray, info: np.ndarray) -> TensorDict:
        """The observation part of a reset or step: the group's keys (batch
        ``[n, a]``) and the state."""
        n, a = self.batch_size[0], self.n_agents
        infos = TensorDict(
            {k: self._tensor(info[:, i : i + 1]).expand(n, a).clone() for i, k in enumerate(INFO_KEYS)},
            batch_size=(n, a),
            device=self.device,
        )
        group = TensorDict({"observation": self._tensor(obs), "info": infos}, batch_size=(n, a), device=self.device)
        return TensorDict({GROUP: group, "state": self._tensor(self._env.state())}, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: Optional[TensorDictBase] = None, **kwargs) -> TensorDictBase:
        n = self.batch_size[0]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            obs = self._env.reset()
        else:
            for e in torch.nonzero(mask.reshape(n, -1).any(-1)).flatten().tolist():
                self._env.reset_env(e)
            obs = self._env.observations()
        info = np.zeros((n, len(INFO_KEYS)), dtype=np.float32)
        false = torch.zeros((n, 1), dtype=torch.bool, device=self.device)
        out = self._observed(obs, info)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        n, a = self.batch_size[0], self.n_agents
        action = tensordict.get((GROUP, "action")).detach().to("cpu", torch.float32).numpy()
        obs, rewards, terminated, truncated, finished = self._env.step(action)
        info = np.zeros((n, len(INFO_KEYS)), dtype=np.float32)
        ended = finished["env"]
        info[ended, 0] = 1.0
        for i, m in enumerate(METRICS, start=1):
            info[ended, i] = finished[m]
        term = self._tensor(terminated, torch.bool).reshape(n, 1)
        trunc = self._tensor(truncated, torch.bool).reshape(n, 1)
        out = self._observed(obs, info)
        out.set((GROUP, "reward"), self._tensor(rewards).reshape(n, 1, 1).expand(n, a, 1).clone())
        out.update({"done": term | trunc, "terminated": term, "truncated": trunc})
        return out

    def _set_seed(self, seed: Optional[int]) -> None:
        # The next full reset starts episode 0 of every env's stream of this seed.
        if seed is not None:
            self._env.reset(int(seed))
            self._args["seed"] = int(seed)


def _rebuild(args: Dict[str, Any], device: str) -> SwarmpilotEnv:
    return SwarmpilotEnv(device=device, **args)
