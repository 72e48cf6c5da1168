"""swarmpilot's scenarios as a BenchMARL task (BenchMARL 1.5).

Import this module only with BenchMARL installed (``pip install benchmarl``); the
rest of the package does not need it::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from swarmpilot.benchmarl import SwarmpilotTask

    experiment = Experiment(
        task=SwarmpilotTask.INSPECT_3X8.get_task(),   # or get_task(config={...})
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=ExperimentConfig.get_from_yaml(),
    )
    experiment.run()

Each task is one built-in scenario flown through ``swarmpilot.torchrl.SwarmpilotEnv``,
vectorised in Rust (``batch_size [n_envs_per_worker]``, as BenchMARL runs VMAS; the
PettingZoo path through TorchRL's ``PettingZooWrapper`` steps one env at a time in
Python): one group ``uav`` of every UAV, continuous actions (the velocity action
``[-1, 1]^2`` by default), the global state for centralised critics (MAPPO, MASAC,
...), and the episode metrics (coverage, delay, energy, ...) reported to BenchMARL's
loggers. A task's config (the defaults below, overridable with
``get_task(config={...})``) is ``scenario``, ``action`` (``velocity`` or ``paper``),
``fault_claims`` (on: the observation our trainer's policies read) and any scenario
override, as ``SwarmpilotEnv`` takes them.
"""

from __future__ import annotations

import copy
from typing import Callable, Dict, List, Optional

from benchmarl.environments.common import Task, TaskClass
from benchmarl.utils import DEVICE_TYPING
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase

from . import METRICS
from .torchrl import GROUP, SwarmpilotEnv

__all__ = ["SwarmpilotClass", "SwarmpilotTask", "TASK_CONFIGS"]

#: The default config of each task (BenchMARL reads tasks' defaults from its own
#: YAML files; these live here instead, with the package).
TASK_CONFIGS: Dict[str, Dict] = {
    "INSPECT_3X8": {"scenario": "3x8", "action": "velocity", "fault_claims": True},
    "INSPECT_5X12": {"scenario": "5x12", "action": "velocity", "fault_claims": True},
    "INSPECT_8X20": {"scenario": "8x20", "action": "velocity", "fault_claims": True},
    "INSPECT_16X40": {"scenario": "16x40", "action": "velocity", "fault_claims": True},
}


class SwarmpilotClass(TaskClass):
    """How BenchMARL builds, describes and logs a swarmpilot task."""

    def get_env_fun(
        self,
        num_envs: int,
        continuous_actions: bool,
        seed: Optional[int],
        device: DEVICE_TYPING,
    ) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError(
                "swarmpilot tasks have continuous actions only (a velocity per UAV): "
                "use an algorithm with continuous actions (MAPPO, IPPO, MASAC, ...)"
            )
        config = copy.deepcopy(self.config)

        def make() -> EnvBase:
            # Vectorised: BenchMARL collects from it as from VMAS, no SerialEnv.
            return SwarmpilotEnv(num_envs=num_envs, seed=seed, device=device, **config)

        return make

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_state(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(env.max_steps)

    def group_map(self, env: EnvBase) -> Dict[str, List[str]]:
        return env.group_map

    def _only(self, env: EnvBase, key: str) -> Composite:
        # Per env: BenchMARL's models take the specs without the env's batch.
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            group_spec = spec[group]
            for k in list(group_spec.keys()):
                if k != key:
                    del group_spec[k]
        if "state" in spec.keys():
            del spec["state"]
        return spec

    def observation_spec(self, env: EnvBase) -> Composite:
        return self._only(env, "observation")

    def info_spec(self, env: EnvBase) -> Optional[Composite]:
        return self._only(env, "info")

    def state_spec(self, env: EnvBase) -> Optional[Composite]:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_mask_spec(self, env: EnvBase) -> Optional[Composite]:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def log_info(batch: TensorDictBase) -> Dict[str, float]:
        """The metrics of the episodes that ended in ``batch`` (the env's flat
        ``ep_*`` info keys where ``ep_done`` is 1), by name
        (``swarmpilot/coverage_rate``, ``swarmpilot/mean_inspection_delay_s``, ...),
        for BenchMARL's loggers; empty when no episode ended."""
        info = batch.get(("next", GROUP, "info"), None)
        if info is None or "ep_done" not in info.keys():
            return {}
        # Every UAV's info holds the same team metrics: read the first one's.
        ended = info.get("ep_done")[..., 0].reshape(-1) > 0
        if not bool(ended.any()):
            return {}
        out = {}
        for name in METRICS:
            key = f"ep_{name}"
            if key in info.keys():
                v = info.get(key)[..., 0].reshape(-1)[ended]
                out[f"swarmpilot/{name}"] = float(v.float().mean())
        return out

    @staticmethod
    def env_name() -> str:
        return "swarmpilot"


class SwarmpilotTask(Task):
    """swarmpilot's built-in scenarios as BenchMARL tasks."""

    INSPECT_3X8 = None
    INSPECT_5X12 = None
    INSPECT_8X20 = None
    INSPECT_16X40 = None

    @staticmethod
    def associated_class():
        return SwarmpilotClass

    def get_from_yaml(self, path: Optional[str] = None) -> TaskClass:
        """The task with its default config (:data:`TASK_CONFIGS`), or the config
        of the YAML file at ``path``."""
        if path is not None:
            return super().get_from_yaml(path)
        return self.get_task(config=copy.deepcopy(TASK_CONFIGS[self.name]))
