"""BenchMARL's MAPPO (or IPPO, MASAC: any algorithm with continuous actions) on a
swarmpilot task, ``swarmpilot.benchmarl``.

    python python/examples/benchmarl_mappo.py [FRAMES] [--algorithm ippo] [--check]

Trains on CPU, then flies the learnt policy (deterministic, 20 episodes) and random
actions on the same env; prints one JSON line; ``--check`` exits 1 unless the policy
learnt past random.
"""

import json
import os
import sys
import tempfile
import time

import torch
from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from torchrl.envs.utils import ExplorationType, set_exploration_type

from swarmpilot.benchmarl import SwarmpilotClass, SwarmpilotTask

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig, "masac": MasacConfig}


def coverage_of(task, policy, episodes: int, seed: int) -> float:
    env = task.get_env_fun(1, True, seed, "cpu")()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.rollout(80 * episodes, policy=policy, break_when_any_done=False)
    return SwarmpilotClass.log_info(td)["swarmpilot/coverage_rate"]


def main() -> int:
    # Small networks: one thread each is fastest, and leaves the others' cores alone.
    torch.set_num_threads(1)
    frames = int(next((a for a in sys.argv[1:] if a.isdigit()), "60000"))
    algo = sys.argv[sys.argv.index("--algorithm") + 1] if "--algorithm" in sys.argv else "mappo"
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_frames = frames
    cfg.on_policy_collected_frames_per_batch = 4000
    cfg.on_policy_n_envs_per_worker = 10
    cfg.on_policy_minibatch_size = 400
    cfg.on_policy_n_minibatch_iters = 4  # BenchMARL's 45 passes cost 10x, for little here
    cfg.off_policy_collected_frames_per_batch = 2000
    cfg.off_policy_n_envs_per_worker = 10
    cfg.off_policy_n_optimizer_steps = 200
    cfg.evaluation = False
    cfg.render = False
    cfg.loggers = ["csv"]
    cfg.checkpoint_interval = 0
    cfg.save_folder = tempfile.mkdtemp(prefix="swarmpilot-benchmarl-")
    task = SwarmpilotTask.INSPECT_3X8.get_task()
    t0 = time.time()
    experiment = Experiment(
        task=task,
        algorithm_config=ALGORITHMS[algo].get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
    )
    experiment.run()
    wall = time.time() - t0
    learnt = coverage_of(task, experiment.policy, 20, 10_000)
    rand = coverage_of(task, None, 20, 10_000)
    print(json.dumps({"example": "benchmarl", "algorithm": algo, "task": "INSPECT_3X8",
                      "frames": frames, "train_s": round(wall, 1), "coverage": learnt,
                      "random_coverage": rand, "logs": cfg.save_folder}))
    if "--check" in sys.argv and not learnt > rand:
        print(f"{algo} did not learn past random: {learnt:.3f} <= {rand:.3f}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
