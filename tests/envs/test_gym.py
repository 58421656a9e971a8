"""The gymnasium adapter ``daim_torchrl.envs.gym``: checker, registration, seeding, rewards, episode end."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from torchrl.envs import GymEnv
from torchrl.envs.utils import check_env_specs

import daim_torchrl.envs.gym as mining_gym
from daim_torchrl.envs.config import MiningConfig
from daim_torchrl.envs.gym import GYM_IDS, MiningGymEnv, register_envs

IDS = sorted(GYM_IDS)


def _go_to_first_unrefined(env: MiningGymEnv) -> np.ndarray:
    """Scripted team: every agent walks to the first unrefined ore and fires. Action (S, 3) float32."""
    st = env.mining_env.state
    stage = st["ore_stage"][0].numpy()
    todo = np.flatnonzero(stage < env.config.num_stages)
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    if todo.size == 0:
        return action
    target = st["ore_position"][0, todo[0]].numpy()
    delta = (target - st["position"][0].numpy()) / env.config.max_speed
    action[:, :2] = np.clip(delta, -1.0, 1.0)
    action[:, 2] = 1.0
    return action


def _map(env: gymnasium.Env) -> tuple[np.ndarray, np.ndarray]:
    st = env.unwrapped.mining_env.state
    return st["ore_position"][0].numpy().copy(), st["ore_kind"][0].numpy().copy()


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_env_checker_passes(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array", coupling=2)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")  # the unbounded observation Box
        check_env(env.unwrapped, skip_render_check=False)


@pytest.mark.parametrize("env_id", IDS)
def test_make_by_id_passes_config_overrides(env_id):
    env = gymnasium.make(env_id, coupling=2, max_speed=3.0)
    inner = env.unwrapped
    assert isinstance(inner, MiningGymEnv)
    assert inner.config.problem == GYM_IDS[env_id]
    assert inner.config.coupling == 2 and inner.config.max_speed == 3.0
    obs, info = env.reset(seed=0)
    cfg = MiningConfig.from_name(GYM_IDS[env_id], coupling=2)
    assert obs.shape == (cfg.team_size, cfg.obs_dim) == env.observation_space.shape
    assert obs.dtype == np.float32
    assert env.action_space.shape == (cfg.team_size, 3)
    assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)
    assert set(info) == {"fitness", "class_fitness", "agent_reward", "step_count"}


def test_unknown_override_is_rejected_by_name():
    """A TypeError in Python's own wording, which TorchRL's GymEnv recognises for ``frameskip``."""
    with pytest.raises(TypeError, match="unexpected keyword argument 'not_a_field'"):
        gymnasium.make(IDS[0], not_a_field=1)
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        MiningGymEnv("cooperative_mining", frameskip=1)
    with pytest.raises(ValueError, match="coupling"):  # a known field out of range stays a ValueError
        gymnasium.make(IDS[0], coupling=0)


@pytest.mark.parametrize("env_id", IDS)
def test_spec_max_episode_steps(env_id):
    assert gymnasium.spec(env_id).max_episode_steps == 50
    assert gymnasium.make(env_id).spec.max_episode_steps == 50


@pytest.mark.parametrize("env_id", IDS)
def test_torchrl_gym_env_builds_and_passes_check_env_specs(env_id):
    """TorchRL's GymEnv passes ``frameskip``; the adapter's TypeError makes it retry without."""
    env = GymEnv(env_id, coupling=2)
    check_env_specs(env, seed=0)
    cfg = MiningConfig.from_name(GYM_IDS[env_id], coupling=2)
    assert env.observation_spec["observation"].shape == (cfg.team_size, cfg.obs_dim)
    assert env.action_spec.shape == (cfg.team_size, 3)
    td = env.rollout(60, break_when_any_done=True)
    assert td.batch_size == (50,)  # TimeLimit / max_steps end the episode at step 50
    assert td["next", "truncated"][-1].item() and not td["next", "done"][:-1].any()
    assert GymEnv(env_id).frame_skip == 1


@pytest.mark.parametrize("env_id", IDS)
def test_module_form_makes_in_a_fresh_process(env_id):
    """``gymnasium.make("daim_torchrl.envs.gym:<id>")`` needs no import of daim_torchrl first (gymnasium 1.x
    reads no ``gymnasium.envs`` entry points, so the bare id needs one)."""
    code = (
        "import sys, gymnasium\n"
        f"env = gymnasium.make('daim_torchrl.envs.gym:{env_id}')\n"
        "obs, info = env.reset(seed=0)\n"
        "print(env.spec.id, env.spec.max_episode_steps, obs.shape, 'daim_torchrl' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    problem = MiningConfig.from_name(GYM_IDS[env_id])
    assert out.stdout.split() == [env_id, "50", f"({problem.team_size},", f"{problem.obs_dim})", "True"]


def test_register_envs_is_idempotent_and_runs_on_import():
    for env_id in IDS:
        assert env_id in gymnasium.registry
    spec_before = {env_id: gymnasium.registry[env_id] for env_id in IDS}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        register_envs()
        register_envs()
    assert not [w for w in caught if "Overriding" in str(w.message)]
    assert all(gymnasium.registry[env_id] is spec_before[env_id] for env_id in IDS)
    assert mining_gym.register_envs is register_envs


@pytest.mark.parametrize("env_id", IDS)
def test_reset_seed_is_deterministic(env_id):
    env = gymnasium.make(env_id)
    obs_a, _ = env.reset(seed=7)
    map_a = _map(env)
    env.step(env.action_space.sample())
    env.reset()  # a plain reset in between must not matter to the next seeded one
    obs_b, _ = env.reset(seed=7)
    map_b = _map(env)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(map_a[0], map_b[0])
    np.testing.assert_array_equal(map_a[1], map_b[1])

    other = gymnasium.make(env_id)  # a fresh env with the same seed gives the same episode start
    obs_c, _ = other.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_c)
    np.testing.assert_array_equal(map_a[0], _map(other)[0])


@pytest.mark.parametrize("env_id", IDS)
def test_different_seeds_give_different_maps(env_id):
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    pos_0, _ = _map(env)
    env.reset(seed=1)
    pos_1, _ = _map(env)
    assert not np.allclose(pos_0, pos_1)


def test_unseeded_reset_keeps_the_shared_map():
    env = gymnasium.make(IDS[0])
    env.reset(seed=3)
    pos, kind = _map(env)
    env.reset()
    np.testing.assert_array_equal(_map(env)[0], pos)
    np.testing.assert_array_equal(_map(env)[1], kind)


@pytest.mark.parametrize("env_id", IDS)
def test_episode_truncates_at_max_steps(env_id):
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    for t in range(1, 51):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert info["step_count"] == t
        if terminated:  # a random team never refines every ore; if it did, the episode would end here
            pytest.fail(f"random team terminated at step {t}")
        assert truncated == (t == 50)


@pytest.mark.parametrize("env_id", IDS)
def test_rewards_sum_to_final_fitness(env_id):
    env = gymnasium.make(env_id)
    inner = env.unwrapped
    _, info = env.reset(seed=0)
    assert info["fitness"] == 0.0
    total, done, steps = 0.0, False, 0
    while not done:
        _, reward, terminated, truncated, info = env.step(_go_to_first_unrefined(inner))
        total += reward
        steps += 1
        done = terminated or truncated
    assert steps <= inner.config.max_steps
    assert info["fitness"] > 0.0  # the scripted team refines at least one ore, so the sum is not trivially 0
    assert total == pytest.approx(info["fitness"], abs=1e-5)
    assert info["class_fitness"].shape == (3,)
    assert info["class_fitness"].sum() > 0


@pytest.mark.parametrize("env_id", IDS)
def test_centred_team_terminates_with_full_fitness(env_id, centred):
    env = gymnasium.make(env_id, **centred)
    inner = env.unwrapped
    env.reset(seed=0)
    fire = np.zeros(env.action_space.shape, dtype=np.float32)
    fire[:, 2] = 1.0
    total = 0.0
    for t in range(1, inner.config.num_stages + 1):
        _, reward, terminated, truncated, info = env.step(fire)
        total += reward
        assert terminated == (t == inner.config.num_stages)
        assert not truncated
    assert info["fitness"] == pytest.approx(1.0)
    assert total == pytest.approx(1.0)


def test_reset_options_override_state():
    env = MiningGymEnv("common_interest_mining", coupling=2)
    classes = [2] * env.mining_env.team_size
    env.reset(seed=0, options={"class": classes})
    assert env.mining_env.state["class"][0].tolist() == classes
    env.reset()  # overrides apply to that reset only
    assert env.mining_env.state["class"][0].tolist() == list(env.config.default_classes)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"classes": classes})
    with pytest.raises(ValueError, match="class"):
        env.reset(options={"class": [0, 1]})


def test_bad_actions_raise():
    env = MiningGymEnv("cooperative_mining", coupling=2)
    env.reset(seed=0)
    bad = np.zeros(env.action_space.shape, dtype=np.float32)
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(bad)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 3), dtype=np.float32))
    obs, *_ = env.step(np.full(env.action_space.shape, 5.0))  # finite out-of-range values are clipped
    assert env.observation_space.contains(obs)


def test_render_modes():
    env = MiningGymEnv("cooperative_mining", render_mode="rgb_array", render_size=64)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    assert MiningGymEnv("cooperative_mining").render() is None
    with pytest.raises(ValueError, match="render_mode"):
        MiningGymEnv("cooperative_mining", render_mode="human")
