"""What the examples share: the coverage a policy flies, beside random's."""

from __future__ import annotations

from typing import Callable, Dict

import numpy as np

import swarmpilot


def coverage(act: Callable[[str, np.ndarray], np.ndarray], scenario: str, episodes: int, seed: int) -> float:
    """Mean coverage rate of ``act(agent, observation) -> action`` over ``episodes``
    episodes of ``scenario`` (seeded from ``seed``)."""
    env = swarmpilot.parallel_env(scenario, seed=seed)
    total = 0.0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        info: Dict = {}
        while env.agents:
            actions = {a: act(a, obs[a]) for a in env.agents}
            obs, _, _, _, infos = env.step(actions)
            info = next(iter(infos.values()), info)
        total += float(info["ep_coverage_rate"])
    return total / episodes


def random_coverage(scenario: str, episodes: int, seed: int) -> float:
    """Coverage of uniformly random velocity actions: the bar to learn past."""
    rng = np.random.default_rng(seed)
    return coverage(
        lambda _a, _o: rng.uniform(-1.0, 1.0, size=2).astype(np.float32), scenario, episodes, seed
    )
