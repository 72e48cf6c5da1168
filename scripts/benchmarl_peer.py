"""BenchMARL's MAPPO or IPPO on swarmpilot: the second peer of results/peer/.

Someone else's trainer on our env. BenchMARL 1.5 trains on ``swarmpilot.benchmarl``'s
task (``swarmpilot.torchrl.SwarmpilotEnv``: our Rust simulator, 32 envs vectorised,
fault claims on, the velocity action, the same seeding as ``swarmpilot train``'s
envs), with BenchMARL's own algorithm and model defaults (its YAML files: MAPPO's or
IPPO's loss, a 256 × 256 tanh MLP for actor and critic, a tanh-normal policy,
γ 0.99, λ 0.9, no entropy bonus, gradient clipping at 5). What this script sets is
the data schedule of our trainer and of the CleanRL-style peer, so every trainer
gets the same data per update: 2 560 frames per batch (32 envs × 80 steps), 5
passes over it in 8 minibatches of 320 frames. BenchMARL's own schedule (45 passes
of 15 minibatches over 6 000 frames: 7.2× the optimizer steps per frame) is more
than this CPU can afford at our budgets. The learning rate keeps BenchMARL's step
size per frame: its 5e-5 × 7.2 = 3.6e-4. (At 7e-4, on-policy MAPPO's rate, both
scenarios' runs learned fast and then collapsed: 3×8 seed 0 fell from a return of
55 at 260 k frames to −48 at 704 k.) Budget: exactly
``--total-env-steps`` frames (env steps), those of our run of the same seed.

Writes OUT/metrics.jsonl (one line per batch: env_steps, episodes, and the batch's
ended episodes' mean reward, coverage, delay, energy; wall_s), OUT/policy.pt (the
policy's state dict) and OUT/result.json: the final policy on the evaluation
episodes (episode 0 of ChaCha8(eval_seed), stream k, for k < eval_episodes: the
episodes of ``swarmpilot eval --seed eval_seed``), in the layout of
scripts/peer_mappo.py's: ``eval`` with its deterministic action (BenchMARL's own
evaluation), ``eval_sampled`` with its actions sampled.

Usage: python scripts/benchmarl_peer.py --algorithm mappo --scenario 3x8 --seed 0 \\
           --total-env-steps 704000 --out DIR
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import tempfile
import time

import numpy as np
import torch
from benchmarl.algorithms import IppoConfig, MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.experiment.callback import Callback
from benchmarl.models.mlp import MlpConfig
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

import swarmpilot
from swarmpilot.benchmarl import SwarmpilotTask
from swarmpilot.torchrl import GROUP, SwarmpilotEnv

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig}
TASKS = {"3x8": "INSPECT_3X8", "5x12": "INSPECT_5X12", "8x20": "INSPECT_8X20"}
#: The data schedule of our trainer (TrainConfig::default()) and of peer_mappo.py.
ENVS, STEPS, PASSES, MINIBATCHES = 32, 80, 5, 8
#: BenchMARL's learning rate (5e-5) times its optimizer steps per frame over ours
#: ((45 · 15 / 6000) / (5 · 8 / 2560) = 7.2): the same step size per frame.
LR = 5e-5 * (45 * 15 / 6000) / (PASSES * MINIBATCHES / (ENVS * STEPS))


def ended_means(info) -> dict:
    """The mean of each metric over the episodes that ended in `info` (a batch's
    ("next", "uav", "info")), or {} when none did."""
    done = info.get("ep_done")[..., 0].reshape(-1) > 0
    if not bool(done.any()):
        return {}
    return {m: float(info.get(f"ep_{m}")[..., 0].reshape(-1)[done].double().mean()) for m in swarmpilot.METRICS} | {
        "ended": int(done.sum())
    }


class Log(Callback):
    """metrics.jsonl, one line per collected batch, in swarmpilot's key names."""

    def __init__(self, path: str):
        super().__init__()
        # BenchMARL pickles its callbacks: no open file here, a path.
        self.path = path
        open(path, "w").close()
        self.t0 = time.perf_counter()
        self.episodes = 0
        self.iteration = 0

    def on_batch_collected(self, batch):
        m = ended_means(batch.get(("next", GROUP, "info")))
        self.episodes += m.get("ended", 0)
        self.iteration += 1
        self.pending = {
            "iteration": self.iteration,
            "episodes": self.episodes,
            "env_steps": int(self.experiment.total_frames),
            "reward": m.get("episode_return"),
            "coverage": m.get("coverage_rate"),
            "delay": m.get("mean_inspection_delay_s"),
            "energy": m.get("energy_j"),
            "iteration_episodes": m.get("ended", 0),
        }

    def on_train_end(self, training_td, group):
        # One group (every UAV): the iteration's line, its update included.
        rec = self.pending | {"wall_s": time.perf_counter() - self.t0}
        with open(self.path, "a") as f:
            f.write(json.dumps(rec) + "\n")


def evaluate(policy, scenario: str, episodes: int, seed: int, exploration=ExplorationType.DETERMINISTIC) -> dict:
    """The policy on episode 0 of every env's stream: its deterministic action
    (BenchMARL's own evaluation, `evaluation_deterministic_actions`), or with
    ``ExplorationType.RANDOM`` its sampled one (torch seeded with `seed`)."""
    torch.manual_seed(seed)
    env = SwarmpilotEnv(scenario, num_envs=episodes, seed=seed)
    metrics = {m: np.full(episodes, np.nan) for m in swarmpilot.METRICS}
    seen = np.zeros(episodes, bool)
    with set_exploration_type(exploration), torch.no_grad():
        td = env.reset()
        for _ in range(env.max_steps):
            td = env.step(policy(td))
            info = td.get(("next", GROUP, "info"))
            ended = (info.get("ep_done")[:, 0] > 0).numpy() & ~seen
            for m in swarmpilot.METRICS:
                metrics[m][ended] = info.get(f"ep_{m}")[:, 0].double().numpy()[ended]
            seen |= ended
            if seen.all():
                break
            td = step_mdp(td)
    return {m: {"mean": float(np.nanmean(v)), "per_episode": v.tolist()} for m, v in metrics.items()}


def main(a) -> None:
    os.makedirs(a.out, exist_ok=True)
    # The code that runs: the checkout's commit, and whether it had changes, at the start.
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                    text=True, check=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = None, None
    torch.set_num_threads(1)
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_frames = a.total_env_steps
    cfg.on_policy_collected_frames_per_batch = ENVS * STEPS
    cfg.on_policy_n_envs_per_worker = ENVS
    cfg.on_policy_minibatch_size = ENVS * STEPS // MINIBATCHES
    cfg.on_policy_n_minibatch_iters = PASSES
    cfg.lr = LR
    cfg.evaluation = False
    cfg.render = False
    cfg.loggers = []
    cfg.create_json = False
    cfg.checkpoint_interval = 0
    cfg.checkpoint_at_end = False
    cfg.save_folder = tempfile.mkdtemp(prefix="swarmpilot-benchmarl-peer-")
    task = getattr(SwarmpilotTask, TASKS[a.scenario]).get_from_yaml()
    log = Log(os.path.join(a.out, "metrics.jsonl"))
    t0 = time.perf_counter()
    experiment = Experiment(
        task=task,
        algorithm_config=ALGORITHMS[a.algorithm].get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=a.seed,
        config=cfg,
        callbacks=[log],
    )
    experiment.run()
    wall = time.perf_counter() - t0
    import benchmarl
    import torchrl

    result = {
        "trainer": f"BenchMARL {a.algorithm.upper()} (scripts/benchmarl_peer.py)",
        "commit": commit,
        "dirty": dirty,
        "versions": {"python": platform.python_version(), "torch": torch.__version__,
                     "torchrl": torchrl.__version__, "benchmarl": benchmarl.__version__},
        "cpu": platform.processor() or platform.machine(),
        "args": vars(a) | {"frames_per_batch": ENVS * STEPS, "envs": ENVS, "passes": PASSES,
                           "minibatches": MINIBATCHES, "lr": LR, "task": task.config},
        "train": {"iterations": log.iteration, "episodes": log.episodes, "env_steps": int(experiment.total_frames),
                  "wall_s": wall},
        "eval_seed": a.eval_seed,
        "eval_episodes": a.eval_episodes,
        "eval": evaluate(experiment.policy, a.scenario, a.eval_episodes, a.eval_seed),
        # The same policy with its actions sampled: BenchMARL's tanh-normal policies
        # fly faster with their noise, which the deterministic action lacks.
        "eval_sampled": evaluate(experiment.policy, a.scenario, a.eval_episodes, a.eval_seed, ExplorationType.RANDOM),
    }
    torch.save(experiment.policy.state_dict(), os.path.join(a.out, "policy.pt"))
    tmp = os.path.join(a.out, "result.json.tmp")
    with open(tmp, "w") as f:
        json.dump(result, f, indent=1)
    os.replace(tmp, os.path.join(a.out, "result.json"))
    e = result["eval"]
    print(f"benchmarl {a.algorithm} {a.scenario} seed {a.seed}: {result['train']['env_steps']} env steps in {wall:.0f} s; "
          f"eval coverage {e['coverage_rate']['mean']:.3f}, delay {e['mean_inspection_delay_s']['mean']:.2f} s, "
          f"return {e['episode_return']['mean']:.1f}")


def parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algorithm", choices=sorted(ALGORITHMS), default="mappo")
    p.add_argument("--scenario", choices=sorted(TASKS), default="3x8")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--total-env-steps", type=int, required=True)
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--eval-seed", type=int, default=1_000_000)
    p.add_argument("--out", required=True)
    return p.parse_args()


if __name__ == "__main__":
    main(parse())
