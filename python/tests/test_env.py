"""The Python package: PettingZoo's own tests on every built-in scenario, the
seeding shared with the trainer's VecEnv, the batched env, rendering and bad input.

Run: ``pip install ./python pytest && pytest python/tests`` (scripts/test.sh
does, in its own venv).
"""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import swarmpilot

SCENARIOS = swarmpilot.scenarios()


def test_the_builtin_scenarios_are_listed():
    assert SCENARIOS == ["3x8", "5x12", "8x20", "16x40"]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_pettingzoo_parallel_api(scenario):
    parallel_api_test(swarmpilot.parallel_env(scenario=scenario), num_cycles=200)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_pettingzoo_seed(scenario):
    parallel_seed_test(lambda: swarmpilot.parallel_env(scenario=scenario))


def test_spaces_and_state():
    env = swarmpilot.parallel_env("5x12", seed=1)
    obs, infos = env.reset()
    assert env.agents == [f"uav_{j}" for j in range(5)]
    for a in env.agents:
        assert env.observation_space(a).shape == (swarmpilot.OBS_DIM,) == (46,)
        assert env.observation_space(a).contains(obs[a])
        sp = env.action_space(a)
        assert list(sp.low) == [-1.0, -1.0] and list(sp.high) == [1.0, 1.0]
    paper = swarmpilot.parallel_env("5x12", action="paper")
    sp = paper.action_space("uav_0")
    assert list(sp.low) == [-1.0, 0.0] and list(sp.high) == [1.0, 1.0]
    s = env.state()
    assert s.shape == env.state_space.shape == (6 * 5 + 3 * 12 + 1,)
    assert env.state_space.contains(s)


def rollout(env, seed, steps_per_episode_cap=10_000, episodes=2):
    """Observations of `episodes` episodes under a fixed action sequence."""
    rng = np.random.default_rng(7)
    out = []
    obs, _ = env.reset(seed=seed)
    for ep in range(episodes):
        if ep > 0:
            obs, _ = env.reset()
        seq = [np.stack([obs[a] for a in env.possible_agents])]
        for _ in range(steps_per_episode_cap):
            act = {a: rng.uniform([-1, 0], [1, 1]).astype(np.float32) for a in env.agents}
            obs, rew, term, trunc, infos = env.step(act)
            seq.append(np.stack([obs[a] for a in env.possible_agents]))
            if not env.agents:
                break
        out.append((np.stack(seq), infos))
    return out


def test_episodes_follow_the_vecenv_streams():
    """reset(seed) then reset() goes through the episodes that env 0 of a batch
    goes through with auto-reset: the trainer's VecEnv seeding."""
    par = rollout(swarmpilot.parallel_env("3x8"), seed=42)
    rng = np.random.default_rng(7)
    b = swarmpilot.BatchedEnv("3x8", num_envs=1, seed=42)
    obs = b.reset(42)
    for seq, infos in par:
        assert np.array_equal(obs[0], seq[0])
        for k in range(1, len(seq)):
            act = rng.uniform([-1, 0], [1, 1], size=(3, 2)).astype(np.float32)
            act = act[np.newaxis]
            obs, rew, term, trunc, fin = b.step(act)
            if k < len(seq) - 1:
                assert np.array_equal(obs[0], seq[k])
        # The episode ended in the batch too, with the same metrics.
        assert list(fin["env"]) == [0]
        ep = infos["uav_0"]["metrics"]
        for m in swarmpilot.METRICS:
            assert fin[m][0] == pytest.approx(ep[m])


def test_infos_carry_the_metrics_and_every_agent_ends_together():
    env = swarmpilot.parallel_env("3x8", seed=0, world={"episode_steps": 12})
    env.reset()
    steps = 0
    while env.agents:
        obs, rew, term, trunc, infos = env.step({a: [0.3, 1.0] for a in env.agents})
        steps += 1
        assert len(set(rew.values())) == 1, "the team reward, the same for every UAV"
    assert steps <= 12
    ep = infos["uav_0"]["metrics"]
    assert set(ep) == set(swarmpilot.METRICS)
    assert 0.0 <= ep["coverage_rate"] <= 1.0
    assert ep["steps"] == steps
    # Gymnasium's RecordEpisodeStatistics keys, as Stable-Baselines3 reads them.
    g = infos["uav_0"]["episode"]
    assert set(g) == {"r", "l", "t"}
    assert g["r"] == pytest.approx(ep["episode_return"]) and g["l"] == steps and g["t"] == pytest.approx(steps * env.dt_s)
    assert infos["uav_0"]["ep_done"] == 1.0
    assert infos["uav_0"]["ep_coverage_rate"] == ep["coverage_rate"]
    assert all(trunc.values()) or all(term.values())
    with pytest.raises(RuntimeError):
        env.step({})


def test_batched_env_auto_resets_and_reports_finished_episodes():
    b = swarmpilot.BatchedEnv("5x12", num_envs=8, seed=3, threads=2)
    assert (b.num_envs, b.num_agents, b.obs_dim, b.action_dim) == (8, 5, 46, 2)
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(b.max_steps):
        act = rng.uniform([-1, 0], [1, 1], size=(8, 5, 2)).astype(np.float32)
        obs, rew, term, trunc, fin = b.step(act)
        assert obs.shape == (8, 5, 46) and obs.dtype == np.float32
        assert rew.shape == (8,) and term.dtype == np.bool_
        assert np.all(np.abs(obs) <= 1.0)
        ended = np.flatnonzero(term | trunc)
        assert list(fin["env"]) == list(ended)
        assert len(fin["coverage_rate"]) == len(ended)
        finished += len(ended)
    # Every env hits the time limit within max_steps, at the latest.
    assert finished >= 8
    assert all(b.is_running(e) for e in range(8))
    assert b.state().shape == (8, b.state_dim)


def test_float64_and_flat_actions_are_taken():
    b = swarmpilot.BatchedEnv("3x8", num_envs=2, seed=1)
    b.step(np.zeros((2, 3, 2), dtype=np.float64))
    b.step(np.zeros(12, dtype=np.float32))
    b.step([[[0.0, 0.5]] * 3] * 2)


def test_frozen_envs_wait_for_reset_env():
    b = swarmpilot.BatchedEnv("3x8", num_envs=2, seed=1, autoreset=False, overrides={"world": {"episode_steps": 3}})
    for _ in range(3):
        b.step(np.zeros((2, 3, 2), dtype=np.float32))
    assert not b.is_running(0) and not b.is_running(1)
    b.reset_env(1)
    assert b.is_running(1) and not b.is_running(0)
    with pytest.raises(IndexError):
        b.reset_env(2)


def test_render_rgb_array_draws_the_flight():
    env = swarmpilot.parallel_env("3x8", seed=5, render_mode="rgb_array")
    env.reset()
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    for _ in range(10):
        env.step({a: [-0.5, 1.0] for a in env.agents})
    later = env.render()
    assert later.shape == first.shape
    assert not np.array_equal(first, later), "the paths are drawn"
    assert swarmpilot.parallel_env("3x8").render() is None
    with pytest.raises(ValueError, match="render_mode"):
        swarmpilot.parallel_env("3x8", render_mode="human")


def test_bad_input_gets_a_clear_error():
    with pytest.raises(ValueError, match="unknown scenario `nope`"):
        swarmpilot.parallel_env("nope")
    with pytest.raises(ValueError, match="v_max_mps"):
        swarmpilot.parallel_env("3x8", uav={"v_max_mps": -1.0})
    with pytest.raises(ValueError, match="unknown field|unknown"):
        swarmpilot.parallel_env("3x8", no_such_field=1)
    with pytest.raises(TypeError, match="not a TOML value"):
        swarmpilot.parallel_env("3x8", uav={"v_max_mps": object()})
    b = swarmpilot.BatchedEnv("3x8", num_envs=2)
    with pytest.raises(ValueError, match=r"actions must be \[num_envs, num_agents, 2\] = \[2, 3, 2\]"):
        b.step(np.zeros((2, 2, 2), dtype=np.float32))
    with pytest.raises(TypeError):
        b.step("left")
    with pytest.raises(TypeError, match="numeric array"):
        b.step([[["a", "b"]] * 3] * 2)
    with pytest.raises(ValueError, match="at least one env"):
        swarmpilot.BatchedEnv("3x8", num_envs=0)
    env = swarmpilot.parallel_env("3x8", seed=0)
    env.reset()
    with pytest.raises(KeyError, match="unknown agent"):
        env.step({"uav_9": [0.0, 0.0]})


def test_overrides_reach_the_scenario():
    text = swarmpilot.scenario_toml("3x8", {"reward": {"w_delay": 1.5}})
    assert "w_delay = 1.5" in text
    env = swarmpilot.parallel_env("3x8", reward={"w_delay": 1.5})
    assert env.max_steps == 80


def test_velocity_action_is_the_runtimes_head():
    u = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -2.0], [0.0, 0.0]], dtype=np.float32)
    a = swarmpilot.velocity_action(u)
    # Heading θ = (σ¹ + 1)·π: east σ¹ = −1, north −0.5, west 0, south 0.5.
    assert a[:, 0] == pytest.approx([-1.0, -0.5, 0.0, 0.5, -1.0])
    assert a[:, 1] == pytest.approx(np.tanh([1.0, 1.0, 1.0, 2.0, 0.0]))
    assert swarmpilot.velocity_action(np.zeros((4, 3, 2), dtype=np.float32)).shape == (4, 3, 2)
    with pytest.raises(ValueError, match="last axis"):
        swarmpilot.velocity_action(np.zeros((4, 3), dtype=np.float32))


def test_the_readmes_python_examples_run():
    import pathlib
    import re

    readme = pathlib.Path(__file__).resolve().parents[3] / "README.md"
    if not readme.exists():
        pytest.skip("not in a swarmpilot checkout")
    text = readme.read_text()
    section = text[text.index("## Python") :]
    section = section[: section.index("\n## ", 4)]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 2
    for b in blocks:
        exec(compile(b, "README.md", "exec"), {})


def test_actions_of_the_wrong_shape_are_refused():
    """Transposed axes or swapped envs and agents hold the right count of values,
    and are still refused; only the exact shape or an explicitly flat array runs."""
    b = swarmpilot.BatchedEnv("3x8", num_envs=2, seed=1)
    for shape in [(2, 2, 3), (3, 2, 2), (6, 2), (2, 6), (1, 2, 3, 2), (12, 1)]:
        with pytest.raises(ValueError, match="actions must be"):
            b.step(np.zeros(shape, dtype=np.float32))
    b.step(np.zeros((2, 3, 2), dtype=np.float32))
    b.step(np.zeros(12, dtype=np.float32))


def test_nonfinite_actions_raise_or_hover_with_a_warning():
    for bad in [np.nan, np.inf, -np.inf]:
        b = swarmpilot.BatchedEnv("3x8", num_envs=2, seed=1)
        act = np.zeros((2, 3, 2), dtype=np.float32)
        act[1, 2, 0] = bad
        with pytest.raises(ValueError, match="env 1, agent 2 is not finite"):
            b.step(act)
    env = swarmpilot.parallel_env("3x8", seed=0)
    env.reset()
    with pytest.raises(ValueError, match="not finite"):
        env.step({"uav_0": [np.nan, 0.0]})
    # Under the flag the agent hovers, and a warning says so.
    b = swarmpilot.BatchedEnv("3x8", num_envs=1, seed=4, nonfinite_actions="hover")
    h = swarmpilot.BatchedEnv("3x8", num_envs=1, seed=4)
    act = np.ones((1, 3, 2), dtype=np.float32) * 0.5
    act[0, 1] = [np.nan, 1.0]
    with pytest.warns(RuntimeWarning, match="1 agents had a NaN"):
        o1 = b.step(act)[0]
    act[0, 1] = [0.0, 0.0]
    o2 = h.step(act)[0]
    assert np.array_equal(o1, o2), "a non-finite action flies as hovering"
    with pytest.raises(ValueError, match="nonfinite_actions"):
        swarmpilot.BatchedEnv("3x8", nonfinite_actions="ignore")


def test_the_velocity_mode_flies_full_speed_in_every_direction():
    """action="velocity" is the paper's action through the simulator's
    velocity_fraction_action: the same flight as the paper's (σ¹, σ²) that names
    the same heading and speed."""
    v = swarmpilot.BatchedEnv("3x8", num_envs=1, seed=2)
    p = swarmpilot.BatchedEnv("3x8", num_envs=1, seed=2, action="paper")
    assert (v.action_mode, p.action_mode) == ("velocity", "paper")
    for angle in np.linspace(0.0, 2 * np.pi, 9)[:-1]:
        u = np.array([np.cos(angle), np.sin(angle)], dtype=np.float32)
        s1 = (angle / np.pi) % 2.0 - 1.0  # θ = (σ¹ + 1)·π, wrapped into [−1, 1)
        ov = v.step(np.tile(u, (1, 3, 1)))[0]
        op = p.step(np.tile(np.array([s1, 1.0], dtype=np.float32), (1, 3, 1)))[0]
        assert np.allclose(ov, op, atol=1e-5)
    # Half the box's radius flies at half speed; beyond the unit circle, at full speed.
    a = swarmpilot.BatchedEnv("3x8", num_envs=1, seed=2)
    b = swarmpilot.BatchedEnv("3x8", num_envs=1, seed=2, action="paper")
    oa = a.step(np.tile(np.array([0.0, 0.5], dtype=np.float32), (1, 3, 1)))[0]
    ob = b.step(np.tile(np.array([-0.5, 0.5], dtype=np.float32), (1, 3, 1)))[0]
    assert np.allclose(oa, ob, atol=1e-5)
    with pytest.raises(ValueError, match="the modes are"):
        swarmpilot.BatchedEnv("3x8", action="polar")


def test_every_agent_has_its_own_spaces():
    env = swarmpilot.parallel_env("3x8")
    spaces_ = [env.action_space(a) for a in env.possible_agents]
    assert len({id(sp) for sp in spaces_}) == len(spaces_)
    spaces_[0].seed(1)
    spaces_[1].seed(1)
    first = spaces_[0].sample()
    assert np.array_equal(first, spaces_[1].sample())
    # Seeding agent 0 again does not move agent 2's stream.
    spaces_[2].seed(5)
    ref = swarmpilot.parallel_env("3x8").action_space("uav_2")
    ref.seed(5)
    spaces_[0].seed(9)
    assert np.array_equal(spaces_[2].sample(), ref.sample())
    obs_spaces = [env.observation_space(a) for a in env.possible_agents]
    assert len({id(sp) for sp in obs_spaces}) == len(obs_spaces)


def test_reset_and_step_infos_have_the_same_flat_keys():
    env = swarmpilot.parallel_env("3x8", seed=3, world={"episode_steps": 5})
    _, infos = env.reset()
    keys = set(infos["uav_0"])
    assert keys == {"ep_done"} | {f"ep_{m}" for m in swarmpilot.METRICS}
    assert all(isinstance(v, float) for v in infos["uav_0"].values())
    while env.agents:
        _, _, _, _, infos = env.step({})
        assert keys <= set(infos["uav_0"])


def test_flat_infos_only_with_nested_info_off_and_it_survives_a_pickle():
    # TorchRL's PettingZooWrapper writes every info key as a tensor: with
    # nested_info=False the last step's info has no dicts, only the flat keys.
    import pickle

    env = swarmpilot.parallel_env("3x8", seed=3, nested_info=False, world={"episode_steps": 5})
    env = pickle.loads(pickle.dumps(env))
    assert env.nested_info is False
    env.reset()
    last = None
    while env.agents:
        _, _, _, _, infos = env.step({})
        last = infos["uav_0"]
    assert set(last) == {"ep_done"} | {f"ep_{m}" for m in swarmpilot.METRICS}
    assert last["ep_done"] == 1.0 and all(isinstance(v, float) for v in last.values())
    # The default keeps Gymnasium's and SB3's nested keys.
    env = swarmpilot.parallel_env("3x8", seed=3, world={"episode_steps": 5})
    env.reset()
    while env.agents:
        _, _, _, _, infos = env.step({})
    assert set(infos["uav_0"]["episode"]) == {"r", "l", "t"}


def test_the_envs_pickle_deepcopy_and_cross_processes(tmp_path):
    import copy
    import multiprocessing as mp
    import pickle

    scen = tmp_path / "s.toml"
    scen.write_text(swarmpilot.scenario_toml("3x8", {"world": {"episode_steps": 7}}))
    b = swarmpilot.BatchedEnv(str(scen), num_envs=3, seed=11, action="paper", fault_claims=True, nonfinite_actions="hover")
    b.step(np.zeros((3, 3, 2), dtype=np.float32))
    c = pickle.loads(pickle.dumps(b))
    scen.unlink()  # the copy carries the scenario itself, not its path
    d = copy.deepcopy(c)
    for x in (c, d):
        assert (x.num_envs, x.seed, x.action_mode, x.fault_claims, x.nonfinite_actions, x.max_steps) == (3, 11, "paper", True, "hover", 7)
        assert np.array_equal(x.reset(11), swarmpilot.BatchedEnv("3x8", num_envs=3, seed=11, fault_claims=True, overrides={"world": {"episode_steps": 7}}).reset(11))
    env = swarmpilot.parallel_env("5x12", seed=8, action="paper", reward={"w_delay": 2.0})
    env.reset()
    env2 = pickle.loads(pickle.dumps(env))
    assert env2.action_mode == "paper" and env2.possible_agents == env.possible_agents
    o1, _ = env2.reset(seed=8)
    o2, _ = swarmpilot.parallel_env("5x12", action="paper", reward={"w_delay": 2.0}).reset(seed=8)
    assert all(np.array_equal(o1[a], o2[a]) for a in o1)
    # A spawned process (no fork: the env crosses as a pickle).
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        out = pool.apply(_first_obs, (env,))
    assert np.array_equal(out, o2["uav_0"])


def _first_obs(env):
    obs, _ = env.reset(seed=8)
    return obs["uav_0"]
