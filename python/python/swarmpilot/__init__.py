"""swarmpilot: the factory-inspection UAV swarm of the MAPPO-LLM paper, for Python.

The world is stepped in Rust (the simulator the swarmpilot trainer learns on):

- ``parallel_env(scenario="3x8", seed=None, action="velocity", **scenario_overrides)``:
  a PettingZoo ``ParallelEnv`` with agents ``uav_0`` ..., Gymnasium ``Box`` spaces for
  the action (a velocity in ``[-1, 1]^2``, or the paper's ``(sigma1, sigma2)`` with
  ``action="paper"``) and the runtime's 46-value observation, ``state()`` for a
  centralised critic and the episode's metrics in ``infos`` (Gymnasium's and SB3's
  ``episode`` keys too). It pickles.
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

    ``action="velocity"`` (default): each agent's action is ``u`` in ``[-1, 1]^2``, the
    velocity ``u * v_max`` (east, north; ``|u|`` clamped to 1). ``action="paper"``: the
    paper's ``(sigma1 in [-1, 1], sigma2 in [0, 1])``, heading ``(sigma1 + 1) * pi``,
    speed ``sigma2 * v_max``. An agent missing from ``step``'s action dict hovers
    (``u = 0``, ``sigma2 = 0``). NaN or infinite actions raise ``ValueError``
    (``nonfinite_actions="hover"``: that agent hovers, with a ``RuntimeWarning``).
    ``fault_claims=True`` gives the observations the trainer's default policies read.

    Infos: every ``reset`` and ``step`` info holds the flat numeric keys ``ep_done``
    (1.0 at an episode's last step, else 0.0) and ``ep_<metric>`` for each of
    ``METRICS`` (the finished episode's value at its last step, else 0.0), so
    wrappers that build their specs from the first info keep them. At the last step
    the info also holds ``episode`` = ``{"r": return, "l": steps, "t": seconds}`` (the keys
    Gymnasium's ``RecordEpisodeStatistics`` writes and Stable-Baselines3 reads; ``t`` is
    the episode's simulated duration, so infos stay a function of the seed) and
    ``metrics``, the episode's metrics by name. ``nested_info=False`` leaves those two
    out, so every info is flat numbers: TorchRL's ``PettingZooWrapper`` (and
    BenchMARL through it, ``swarmpilot.benchmarl``) writes every info key as a tensor
    and cannot take a dict.

    The env pickles and deep-copies (SuperSuit's vector envs, spawned processes): the
    copy is this env's scenario and arguments, not its episode in progress; call
    ``reset`` on it.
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
        action: str = "velocity",
        fault_claims: bool = False,
        nonfinite_actions: str = "raise",
        nested_info: bool = True,
        **scenario_overrides: Any,
    ):
        env = BatchedEnv(
            scenario,
            num_envs=1,
            seed=0 if seed is None else int(seed),
            autoreset=False,
            overrides=scenario_overrides or None,
            action=action,
            fault_claims=fault_claims,
            nonfinite_actions=nonfinite_actions,
        )
        self._setup(env, seed, render_mode, nested_info)

    def _setup(
        self,
        env: BatchedEnv,
        seed: Optional[int],
        render_mode: Optional[str],
        nested_info: bool = True,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r}: the modes are {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self.nested_info = bool(nested_info)
        self._seed = seed
        self._env = env
        self._needs_seed = True
        n = env.num_agents
        self.possible_agents = [f"uav_{j}" for j in range(n)]
        self.agents: list = []
        self._index = {a: j for j, a in enumerate(self.possible_agents)}
        low = np.asarray(env.action_low, dtype=np.float32)
        high = np.asarray(env.action_high, dtype=np.float32)
        # One space object per agent: seeding one agent's space leaves the others'.
        self.observation_spaces = {
            a: spaces.Box(-1.0, 1.0, shape=(OBS_DIM,), dtype=np.float32)
            for a in self.possible_agents
        }
        self.action_spaces = {
            a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents
        }
        self.state_space = spaces.Box(-1.0, 1.0, shape=(env.state_dim,), dtype=np.float32)
        self.max_steps = env.max_steps
        self.dt_s = env.dt_s
        self.scenario_name = env.scenario_name
        self.action_mode = env.action_mode
        self._return = 0.0
        self._steps = 0
        if render_mode == "rgb_array":
            env.record(0, "python")

    def __reduce__(self):
        return (
            _rebuild_parallel_env,
            (self._env, self._seed, self.render_mode, self.nested_info),
        )

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def _obs_dict(self, obs: np.ndarray) -> Dict[str, np.ndarray]:
        return {a: obs[0, j] for j, a in enumerate(self.possible_agents)}

    @staticmethod
    def _flat_info(values: Optional[Dict[str, float]]) -> Dict[str, Any]:
        info: Dict[str, Any] = {"ep_done": 0.0 if values is None else 1.0}
        for k in METRICS:
            info[f"ep_{k}"] = 0.0 if values is None else values[k]
        return info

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
        self._return = 0.0
        self._steps = 0
        return self._obs_dict(obs), {a: self._flat_info(None) for a in self.agents}

    def step(self, actions: Dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset() first")
        act = np.zeros((1, len(self.possible_agents), ACTION_DIM), dtype=np.float32)
        for a, v in actions.items():
            j = self._index.get(a)
            if j is None:
                raise KeyError(f"unknown agent {a!r}: the agents are {self.possible_agents}")
            v = np.asarray(v, dtype=np.float32)
            if v.size != ACTION_DIM:
                raise ValueError(
                    f"the action of {a} must hold {ACTION_DIM} values, got shape {v.shape}"
                )
            act[0, j] = v.reshape(ACTION_DIM)
        obs, rew, term, trunc, finished = self._env.step(act)
        r = float(rew[0])
        self._return += r
        self._steps += 1
        done_t, done_tr = bool(term[0]), bool(trunc[0])
        rewards = {a: r for a in self.agents}
        terminations = {a: done_t for a in self.agents}
        truncations = {a: done_tr for a in self.agents}
        if len(finished["env"]) > 0:
            metrics = {k: float(finished[k][0]) for k in METRICS}
            episode = {
                "r": metrics["episode_return"],
                "l": int(metrics["steps"]),
                "t": float(int(metrics["steps"]) * self.dt_s),
            }
            if self.nested_info:
                infos = {
                    a: {
                        **self._flat_info(metrics),
                        "episode": dict(episode),
                        "metrics": dict(metrics),
                    }
                    for a in self.agents
                }
            else:
                infos = {a: self._flat_info(metrics) for a in self.agents}
        else:
            infos = {a: self._flat_info(None) for a in self.agents}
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


def _rebuild_parallel_env(
    env: BatchedEnv,
    seed: Optional[int],
    render_mode: Optional[str],
    nested_info: bool = True,
):
    e = SwarmParallelEnv.__new__(SwarmParallelEnv)
    e._setup(env, seed, render_mode, nested_info)
    return e


def parallel_env(
    scenario: str = "3x8",
    seed: Optional[int] = None,
    render_mode: Optional[str] = None,
    action: str = "velocity",
    fault_claims: bool = False,
    nonfinite_actions: str = "raise",
    nested_info: bool = True,
    **scenario_overrides: Any,
) -> SwarmParallelEnv:
    """A PettingZoo ``ParallelEnv`` of ``scenario`` (a built-in name, see
    ``scenarios()``, or a scenario file), with scenario fields overridden by keyword:
    ``parallel_env("5x12", reward={"w_delay": 1.0}, uav={"obs_radius_m": 50.0})``.
    ``action``, ``fault_claims``, ``nonfinite_actions`` and ``nested_info``: see
    ``SwarmParallelEnv``.
    """
    return SwarmParallelEnv(
        scenario,
        seed=seed,
        render_mode=render_mode,
        action=action,
        fault_claims=fault_claims,
        nonfinite_actions=nonfinite_actions,
        nested_info=nested_info,
        **scenario_overrides,
    )
