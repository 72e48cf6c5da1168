"""swarmpilot: the factory-inspection UAV swarm of the MAPPO-LLM paper, for Python.

The world is stepped in Rust (the simulator the swarmpilot trainer learns on):

- ``parallel_env(scenario="3x8", seed=None, **scenario_overrides)``: a PettingZoo
  ``ParallelEnv`` with agents ``uav_0`` ..., Gymnasium ``Box`` spaces for the paper's
  action ``(sigma1, sigma2)`` and the runtime's 46-value observation, ``state()`` for a
  centralised critic and the episode's metrics in ``infos``.
- ``BatchedEnv(scenario, num_envs, ...)``: many envs at once, NumPy arrays in and out,
  auto-reset, the same seeding as the trainer's ``VecEnv``.

Every UAV receives the team reward of eq. (10); an episode ends for every UAV at once
(all faults inspected or every UAV out of energy: terminated; the time limit: truncated).
"""

from __future__ import annotations

import os
from typing import Any, Dict, Optional

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ._core import (
    ACTION_DIM,
    ACTION_HIGH,
    ACTION_LOW,
    METRICS,
    OBS_DIM,
    BatchedEnv,
    scenario_toml,
    scenarios,
    velocity_action,
)

__all__ = [
    "ACTION_DIM",
    "ACTION_HIGH",
    "ACTION_LOW",
    "METRICS",
    "OBS_DIM",
    "BatchedEnv",
    "SwarmParallelEnv",
    "parallel_env",
    "scenario_toml",
    "scenarios",
    "velocity_action",
]


def _fresh_seed() -> int:
    return int.from_bytes(os.urandom(8), "little")


class SwarmParallelEnv(ParallelEnv):
    """One factory-inspection episode at a time, as a PettingZoo ``ParallelEnv``.

    Seeding follows the trainer's ``VecEnv``: ``reset(seed=s)`` starts episode 0 of
    ChaCha8(s), stream 0, and each later ``reset()`` without a seed starts the next
    episode of that stream, so the episodes are those the trainer's env 0 goes
    through after ``VecEnv::reset(s)``. Without any seed, the first reset draws one
    from the OS.

    An agent missing from ``step``'s action dict hovers (``sigma2 = 0``).
    """

    metadata = {
        "name": "swarmpilot_factory_v0",
        "render_modes": ["rgb_array"],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str = "3x8",
        seed: Optional[int] = None,
        render_mode: Optional[str] = None,
        **scenario_overrides: Any,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r}: the modes are {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self._seed = seed
        self._env = BatchedEnv(
            scenario,
            num_envs=1,
            seed=0 if seed is None else int(seed),
            autoreset=False,
            overrides=scenario_overrides or None,
        )
        self._needs_seed = True
        n = self._env.num_agents
        self.possible_agents = [f"uav_{j}" for j in range(n)]
        self.agents: list = []
        self._index = {a: j for j, a in enumerate(self.possible_agents)}
        self._obs_space = spaces.Box(-1.0, 1.0, shape=(OBS_DIM,), dtype=np.float32)
        self._act_space = spaces.Box(
            np.asarray(ACTION_LOW, dtype=np.float32),
            np.asarray(ACTION_HIGH, dtype=np.float32),
            dtype=np.float32,
        )
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        self.state_space = spaces.Box(
            -1.0, 1.0, shape=(self._env.state_dim,), dtype=np.float32
        )
        self.max_steps = self._env.max_steps
        self.dt_s = self._env.dt_s
        self.scenario_name = self._env.scenario_name
        if render_mode == "rgb_array":
            self._env.record(0, "python")

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def _obs_dict(self, obs: np.ndarray) -> Dict[str, np.ndarray]:
        return {a: obs[0, j] for j, a in enumerate(self.possible_agents)}

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        if seed is None and self._needs_seed:
            seed = self._seed if self._seed is not None else _fresh_seed()
        if seed is not None:
            obs = self._env.reset(int(seed) % (1 << 64))
        else:
            self._env.reset_env(0)
            obs = self._env.observations()
        self._needs_seed = False
        self.agents = list(self.possible_agents)
        return self._obs_dict(obs), {a: {} for a in self.agents}

    def step(self, actions: Dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset() first")
        act = np.zeros((1, len(self.possible_agents), ACTION_DIM), dtype=np.float32)
        for a, v in actions.items():
            j = self._index.get(a)
            if j is None:
                raise KeyError(f"unknown agent {a!r}: the agents are {self.possible_agents}")
            act[0, j] = np.asarray(v, dtype=np.float32).reshape(ACTION_DIM)
        obs, rew, term, trunc, finished = self._env.step(act)
        r = float(rew[0])
        done_t, done_tr = bool(term[0]), bool(trunc[0])
        rewards = {a: r for a in self.agents}
        terminations = {a: done_t for a in self.agents}
        truncations = {a: done_tr for a in self.agents}
        if len(finished["env"]) > 0:
            episode = {k: float(finished[k][0]) for k in METRICS}
            infos = {a: {"episode": episode} for a in self.agents}
        else:
            infos = {a: {} for a in self.agents}
        obs_d = self._obs_dict(obs)
        if done_t or done_tr:
            self.agents = []
        return obs_d, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        return self._env.state()[0]

    def render(self):
        """The episode so far, drawn by the flight renderer (``swarmpilot render``'s
        picture), as ``uint8[height, width, 3]``; ``None`` without a render mode."""
        if self.render_mode is None:
            return None
        return self._env.frame()

    def close(self):
        pass


def parallel_env(
    scenario: str = "3x8",
    seed: Optional[int] = None,
    render_mode: Optional[str] = None,
    **scenario_overrides: Any,
) -> SwarmParallelEnv:
    """A PettingZoo ``ParallelEnv`` of ``scenario`` (a built-in name, see
    ``scenarios()``, or a scenario file), with scenario fields overridden by keyword:
    ``parallel_env("5x12", reward={"w_delay": 1.0}, uav={"obs_radius_m": 50.0})``.
    """
    return SwarmParallelEnv(scenario, seed=seed, render_mode=render_mode, **scenario_overrides)
