"""TorchRL API contract of ``MiningEnv`` (issue 2: "The environments", "Precise rules", "Bad input", "Must show").

Specs, TorchRL integrations (``check_env_specs``, ``Collector``, ``SerialEnv``, ``RewardSum``), key shapes and
dtypes, seeding and map layouts, partial resets with overrides, auto-reset at truncation, and bad input.
The rules of a step themselves are checked against the reference implementation elsewhere.
"""

from __future__ import annotations

import functools

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import RewardSum, SerialEnv, TransformedEnv
from torchrl.envs.utils import RandomPolicy, check_env_specs, step_mdp

from daim_torchrl import keys
from daim_torchrl.envs import MiningConfig, MiningEnv, make_env

OBS_DIM = {"cooperative_mining": 16, "common_interest_mining": 24}
NUM_STAGES = {"cooperative_mining": 3, "common_interest_mining": 2}
CENTRE = 50.0


def _equal_tds(a: TensorDict, b: TensorDict) -> bool:
    ka = set(a.keys(True, True))
    return ka == set(b.keys(True, True)) and all(torch.equal(a.get(k), b.get(k)) for k in ka)


def _run(env, actions: torch.Tensor) -> TensorDict:
    """Reset, then step through ``actions`` (T, B, S, 3); returns the reset output and stacked "next" (B, T)."""
    td = env.reset()
    out = [td.clone()]
    for action in actions:
        td = env.step(td.set(keys.ACTION, action))
        out.append(td["next"].clone())
        td = step_mdp(td)
    return out[0], torch.stack(out[1:], dim=1)


# ---------------------------------------------------------------------------------------------- specs
@pytest.mark.parametrize("num_envs", [1, 64])
def test_check_env_specs_cpu(preset, num_envs):
    env = make_env(preset, num_envs=num_envs, seed=0)
    check_env_specs(env, seed=1)
    assert env.batch_size == torch.Size([num_envs])


@pytest.mark.gpu
@pytest.mark.parametrize("num_envs", [1, 64])
def test_check_env_specs_cuda(preset, num_envs):
    env = make_env(preset, num_envs=num_envs, device="cuda", seed=0)
    check_env_specs(env, seed=1)
    td = env.rollout(3)
    assert td.device.type == "cuda"
    assert td["next"][keys.OBSERVATION].device.type == "cuda"
    assert td["next"][keys.ORE_STAGE].device.type == "cuda"


def test_action_spec(preset):
    env = make_env(preset, num_envs=5, seed=0)
    spec = env.full_action_spec[keys.ACTION]
    assert spec.shape == (5, env.team_size, 3)
    assert spec.dtype == torch.float32
    assert torch.all(spec.space.low == -1.0) and torch.all(spec.space.high == 1.0)
    assert env.action_keys == [keys.ACTION]


# ---------------------------------------------------------------------------------------------- shapes
def _expected_shapes(env) -> dict:
    B, S, K = env.batch_size[0], env.team_size, env.num_ores
    f32, i64, b = torch.float32, torch.int64, torch.bool
    return {
        keys.AGENT_CLASS: ((B, S), i64),
        keys.AGENT_POSITION: ((B, S, 2), f32),
        keys.OBSERVATION_RADIUS: ((B, S), f32),
        keys.ORE_POSITION: ((B, K, 2), f32),
        keys.ORE_KIND: ((B, K), i64),
        keys.ORE_STAGE: ((B, K), i64),
        keys.ORE_VALUE: ((B, K), f32),
        keys.OBSERVATION: ((B, S, OBS_DIM[env.config.problem]), f32),
        keys.TEAM_FITNESS: ((B, 1), f32),
        keys.CLASS_FITNESS: ((B, 3), f32),
        keys.DONE: ((B, 1), b),
        keys.TERMINATED: ((B, 1), b),
        keys.TRUNCATED: ((B, 1), b),
    }


def test_reset_and_step_shapes_and_dtypes(preset):
    env = make_env(preset, num_envs=3, seed=0)
    expected = _expected_shapes(env)
    td = env.reset()
    for key, (shape, dtype) in expected.items():
        assert td.get(key).shape == shape, key
        assert td.get(key).dtype == dtype, key
    td = env.step(td.set(keys.ACTION, env.full_action_spec[keys.ACTION].rand()))
    nxt = td["next"]
    step_expected = dict(expected)
    step_expected[keys.TEAM_REWARD] = ((3, 1), torch.float32)
    step_expected[keys.AGENT_REWARD] = ((3, env.team_size, 1), torch.float32)
    for key, (shape, dtype) in step_expected.items():
        assert nxt.get(key).shape == shape, key
        assert nxt.get(key).dtype == dtype, key
    assert td.get(keys.ACTION).dtype == torch.float32


def test_one_reward_key_team_reward_is_an_observation(preset):
    """TorchRL conformance: ``env.reward_key`` is ("agents", "reward"); the team reward is in the observation
    spec, (B, 1), at reset (0) and after every step; ``n_agents`` is the team size."""
    env = make_env(preset, num_envs=3, seed=0, coupling=2)
    assert env.reward_keys == [keys.AGENT_REWARD]
    assert env.reward_key == keys.AGENT_REWARD
    assert env.n_agents == env.team_size == env.config.team_size == 8
    assert env.full_observation_spec[keys.TEAM_REWARD].shape == (3, 1)
    assert keys.TEAM_REWARD not in env.full_reward_spec.keys(True)
    assert env.done_keys == [keys.DONE, keys.TERMINATED, keys.TRUNCATED]  # root only, as VMAS
    td = env.reset()
    assert torch.equal(td[keys.TEAM_REWARD], torch.zeros(3, 1))
    td = env.rollout(4)
    assert td["next", keys.TEAM_REWARD].shape == (3, 4, 1)
    assert td[keys.TEAM_REWARD].shape == (3, 4, 1)  # carried to the root by step_mdp, as any observation
    assert torch.equal(td[keys.TEAM_REWARD][:, 1:], td["next", keys.TEAM_REWARD][:, :-1])


@pytest.mark.parametrize("mode", ["dense", "team", "mixed"])
def test_agent_reward_modes(preset, mode, centred, action_sequence):
    """("agents", "reward") by ``agent_reward``, against the default env (whose agents' reward is r_d) run on
    the same seed and actions: the rules, observations and team reward are the same in every mode."""
    w = 0.25
    dense_env = make_env(preset, num_envs=4, seed=3, **centred)
    env = make_env(preset, num_envs=4, seed=3, agent_reward=mode, team_reward_weight=w, **centred)
    check_env_specs(env, seed=0)
    dense_env.set_seed(0)
    env.set_seed(0)
    actions = action_sequence(env, 6, seed=1)
    actions[..., :2] *= 0.2  # small moves around the centre, always firing: ores get refined
    actions[..., 2] = 1.0
    (_, d), (_, m) = _run(dense_env, actions), _run(env, actions)
    for key in (keys.OBSERVATION, keys.TEAM_REWARD, keys.TEAM_FITNESS, keys.ORE_STAGE, keys.DONE):
        assert torch.equal(d.get(key), m.get(key)), key
    r_d, team = d.get(keys.AGENT_REWARD), d.get(keys.TEAM_REWARD).unsqueeze(-2).expand_as(d.get(keys.AGENT_REWARD))
    expected = {"dense": r_d, "team": team, "mixed": (1 - w) * r_d + w * team}[mode]
    got = m.get(keys.AGENT_REWARD)
    assert got.shape == (4, 6, env.n_agents, 1)
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-7)
    assert team.sum() > 0 and r_d.sum() > 0  # centred ores are refined, so every mode is non-trivial here
    if mode != "dense":
        assert not torch.equal(got, r_d)


def test_default_classes_team_size_obs_dim(preset):
    for coupling in (1, 2, 3, 6):
        env = make_env(preset, num_envs=2, seed=0, coupling=coupling)
        assert env.team_size == 4 * coupling
        td = env.reset()
        expected = torch.arange(4 * coupling) % 3
        assert torch.equal(td[keys.AGENT_CLASS], expected.expand(2, -1))
        assert td[keys.OBSERVATION].shape[-1] == OBS_DIM[preset]
        assert env.config.obs_dim == OBS_DIM[preset]


def test_explicit_team_size_default_classes_cycle(preset):
    env = make_env(preset, num_envs=1, seed=0, coupling=2, team_size=7)
    assert torch.equal(env.reset()[keys.AGENT_CLASS][0], torch.tensor([0, 1, 2, 0, 1, 2, 0]))


# ---------------------------------------------------------------------------------------------- seeding
def test_same_seed_same_rollout(preset, action_sequence):
    a = make_env(preset, num_envs=4, seed=11)
    b = make_env(preset, num_envs=4, seed=11)
    actions = action_sequence(a, 12, seed=3)
    (ra0, ra), (rb0, rb) = _run(a, actions), _run(b, actions)
    assert ra.batch_size == (4, 12)
    assert _equal_tds(ra0, rb0)
    assert _equal_tds(ra, rb)
    # and a third env with another seed does not reproduce it
    _, rc = _run(make_env(preset, num_envs=4, seed=12), actions)
    assert not torch.equal(ra[keys.OBSERVATION], rc[keys.OBSERVATION])


def test_step_tensors_equals_step(preset, action_sequence):
    """The TorchRL-free step used by evaluate_teams computes exactly what env.step returns under "next"."""
    a = make_env(preset, num_envs=5, seed=4)
    b = make_env(preset, num_envs=5, seed=4)
    actions = action_sequence(a, 15, seed=2)
    _, ra = _run(a, actions)
    b.reset()
    for t, action in enumerate(actions):
        out = b.step_tensors(action)
        nxt = ra[:, t]
        assert torch.equal(out.observation, nxt[keys.OBSERVATION])
        assert torch.equal(out.agent_reward, nxt[keys.AGENT_REWARD])
        assert torch.equal(out.reward, nxt[keys.TEAM_REWARD])
        assert torch.equal(out.fitness, nxt[keys.TEAM_FITNESS].squeeze(-1))
        assert torch.equal(out.class_fitness, nxt[keys.CLASS_FITNESS])
        assert torch.equal(out.terminated, nxt[keys.TERMINATED])
        assert torch.equal(out.truncated, nxt[keys.TRUNCATED])
        assert torch.equal(out.in_range.squeeze(-1), nxt[keys.AGENT_IN_RANGE])
        assert torch.equal(b.state["ore_stage"], nxt[keys.ORE_STAGE])
    with pytest.raises(ValueError, match="NaN or inf"):
        b.step_tensors(torch.full_like(actions[0], float("nan")))


@pytest.mark.slow
def test_compile_rules_matches_eager(preset, action_sequence):
    """MiningEnv(compile_rules=True) runs the same rules through torch.compile: equal to float tolerance."""
    eager = make_env(preset, num_envs=4, seed=9)
    compiled = make_env(preset, num_envs=4, seed=9, compile_rules=True)
    assert compiled.compile_rules and not eager.compile_rules
    actions = action_sequence(eager, 12, seed=5)
    (e0, e), (c0, c) = _run(eager, actions), _run(compiled, actions)
    assert set(e0.keys(True, True)) == set(c0.keys(True, True))
    for key in e0.keys(True, True):  # the reset's observation is compiled too
        if key == keys.OBSERVATION:
            torch.testing.assert_close(c0.get(key), e0.get(key), rtol=1e-5, atol=1e-5)
        else:
            assert torch.equal(c0.get(key), e0.get(key)), key
    for key in (keys.OBSERVATION, keys.AGENT_REWARD, keys.TEAM_REWARD, keys.TEAM_FITNESS, keys.AGENT_POSITION):
        torch.testing.assert_close(c.get(key), e.get(key), rtol=1e-5, atol=1e-5)
    for key in (keys.ORE_STAGE, keys.CLASS_FITNESS, keys.DONE, keys.TERMINATED, keys.TRUNCATED):
        assert torch.equal(c.get(key), e.get(key)), key


def _linear_policy(obs: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """A pure tensor policy whose actions depend on the observation, for act_and_step."""
    return torch.tanh(obs @ w)


@pytest.mark.parametrize("compile_rules", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_act_and_step_equals_acting_then_step(preset, compile_rules):
    """act_and_step(policy, w) is policy(obs, w) on the current observation followed by step: exactly so eager,
    to float tolerance when the policy is compiled into the step's graph."""
    env = make_env(preset, num_envs=4, seed=21, compile_rules=compile_rules)
    ref = make_env(preset, num_envs=4, seed=21)
    with pytest.raises(RuntimeError, match="reset"):
        env.act_and_step(_linear_policy, torch.zeros(1))
    # small weights: float32 rounding differences of compiled kernels are not amplified over the 20 steps
    w = 0.3 * torch.randn(env.config.obs_dim, 3, generator=torch.Generator().manual_seed(0))
    env.reset()
    td = ref.reset()
    for _ in range(20):
        action, out = env.act_and_step(_linear_policy, w)
        expected_action = _linear_policy(td[keys.OBSERVATION], w)
        td.set(keys.ACTION, expected_action)
        nxt = ref.step(td)[keys.NEXT]
        # Compiled kernels reorder the observation's sums (about 1e-5 relative per step in float32, see
        # test_compile_rules_matches_eager); here the actions feed back, so 20 steps may add up to ~1e-4.
        tol = {"rtol": 1e-4, "atol": 1e-4} if compile_rules else {"rtol": 0.0, "atol": 0.0}
        torch.testing.assert_close(action, expected_action, **tol)
        torch.testing.assert_close(out.observation, nxt[keys.OBSERVATION], **tol)
        torch.testing.assert_close(out.agent_reward, nxt[keys.AGENT_REWARD], **tol)
        torch.testing.assert_close(out.fitness, nxt[keys.TEAM_FITNESS].squeeze(-1), **tol)
        assert torch.equal(out.class_fitness, nxt[keys.CLASS_FITNESS])
        assert torch.equal(out.terminated, nxt[keys.TERMINATED]) and torch.equal(out.truncated, nxt[keys.TRUNCATED])
        if not compile_rules:  # compiled, a position on the radius may round to the other side
            assert torch.equal(out.in_range.squeeze(-1), nxt[keys.AGENT_IN_RANGE])
        td = nxt
    before = env.state
    with pytest.raises(ValueError, match="NaN or inf"):
        env.act_and_step(_linear_policy, torch.full_like(w, float("nan")))
    assert all(torch.equal(before[k], v) for k, v in env.state.items())  # a bad action changes nothing


def test_compile_rules_must_be_a_bool():
    with pytest.raises(TypeError, match="compile_rules"):
        make_env("cooperative_mining", num_envs=1, seed=0, compile_rules="yes")


def test_different_seeds_different_maps(preset):
    maps = [make_env(preset, num_envs=2, seed=s).reset()[keys.ORE_POSITION] for s in (0, 1, 2)]
    for i in range(3):
        for j in range(i + 1, 3):
            assert not torch.allclose(maps[i], maps[j])


def test_different_seeds_different_spawns(preset):
    a = make_env(preset, num_envs=2, seed=0).reset()
    b = make_env(preset, num_envs=2, seed=1).reset()
    assert not torch.allclose(a[keys.AGENT_POSITION], b[keys.AGENT_POSITION])
    assert not torch.allclose(a[keys.OBSERVATION_RADIUS], b[keys.OBSERVATION_RADIUS])


def test_set_seed_redraws_map_like_fresh_env(preset):
    env = make_env(preset, num_envs=3, seed=1)
    old_map = env.reset()[keys.ORE_POSITION]
    env.set_seed(5)
    new = env.reset()
    fresh = make_env(preset, num_envs=3, seed=5).reset()
    assert not torch.allclose(old_map, new[keys.ORE_POSITION])
    assert torch.equal(new[keys.ORE_POSITION], fresh[keys.ORE_POSITION])
    assert torch.equal(new[keys.ORE_KIND], fresh[keys.ORE_KIND])
    assert torch.equal(new[keys.ORE_VALUE], fresh[keys.ORE_VALUE])


def test_set_seed_resets_generator(preset):
    env = make_env(preset, num_envs=3, seed=1)
    env.set_seed(9)
    first = env.reset()
    env.reset()  # advances the generator
    env.set_seed(9)
    again = env.reset()
    assert _equal_tds(first, again)


def test_shared_layout_by_default(preset):
    env = make_env(preset, num_envs=5, seed=0)
    a = env.reset()
    b = env.reset()
    for key in (keys.ORE_POSITION, keys.ORE_KIND, keys.ORE_VALUE):
        assert torch.equal(a[key], a[key][:1].expand_as(a[key])), key  # every row the same map
        assert torch.equal(a[key], b[key]), key  # and the same map at every reset
    # agent spawns are still drawn per row and per reset
    assert not torch.allclose(a[keys.AGENT_POSITION][0], a[keys.AGENT_POSITION][1])
    assert not torch.allclose(a[keys.AGENT_POSITION], b[keys.AGENT_POSITION])


def test_randomize_layout(preset):
    env = make_env(preset, num_envs=5, seed=0, randomize_layout=True)
    a = env.reset()
    b = env.reset()
    pa, pb = a[keys.ORE_POSITION], b[keys.ORE_POSITION]
    for i in range(5):
        for j in range(i + 1, 5):
            assert not torch.allclose(pa[i], pa[j])
        assert not torch.allclose(pa[i], pb[i])
    # every row's kinds are a permutation of the preset's ore counts, with the preset's values
    counts = env.config.ore_counts
    expected_kinds = torch.repeat_interleave(torch.arange(len(counts)), torch.tensor(counts))
    values = torch.tensor(env.config.ore_values)
    for td in (a, b):
        assert torch.equal(td[keys.ORE_KIND].sort(-1).values, expected_kinds.expand(5, -1))
        assert torch.equal(td[keys.ORE_VALUE], values[td[keys.ORE_KIND]])


# ---------------------------------------------------------------------------------------------- resets
def _progressed_cm_env(centred):
    """CM env, 4 rows, all ores at the centre, after 2 steps of small random moves while firing.

    Returns (env, td after step_mdp). Every ore is then at stage 2, class_fitness is (4, 4, 0), step count 2.
    """
    env = make_env("cooperative_mining", num_envs=4, seed=0, **centred)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(2):
        action = torch.rand(4, env.team_size, 3, generator=gen) - 0.5  # moves of at most 0.5 * max_speed
        action[..., 2] = 1.0
        td = step_mdp(env.step(td.set(keys.ACTION, action)))
    assert torch.all(td[keys.ORE_STAGE] == 2)
    assert torch.equal(td[keys.CLASS_FITNESS], torch.tensor([[4.0, 4.0, 0.0]]).expand(4, -1))
    assert torch.all(env.state["step_count"] == 2)
    return env, td


def test_partial_reset_keeps_other_rows(override_td, centred):
    env, td = _progressed_cm_env(centred)
    before = td.clone()
    mask = torch.tensor([True, False, True, False])
    kept, fresh = ~mask, mask
    out = env.reset(override_td(env, {}, reset=mask))  # only "_reset": no overrides
    st = env.state
    assert torch.equal(st["step_count"], torch.tensor([0, 2, 0, 2]))
    assert torch.equal(st["position"][kept], before[keys.AGENT_POSITION][kept])
    assert torch.equal(st["observation_radius"][kept], before[keys.OBSERVATION_RADIUS][kept])
    assert torch.all(st["ore_stage"][kept] == 2)
    assert torch.equal(st["class_fitness"][kept], before[keys.CLASS_FITNESS][kept])
    # reset rows: fresh episode, in the state and in the reset output
    for view in (out[keys.ORE_STAGE][fresh], st["ore_stage"][fresh]):
        assert torch.all(view == 0)
    for view in (out[keys.CLASS_FITNESS][fresh], st["class_fitness"][fresh], out[keys.TEAM_FITNESS][fresh]):
        assert torch.all(view == 0)
    assert torch.all(out[keys.AGENT_POSITION][fresh] == CENTRE)  # spawn radius 0
    assert not torch.any(before[keys.AGENT_POSITION][fresh] == CENTRE)  # they had moved away
    # the next step (no move, no fire) reports the kept rows unchanged and the reset rows fresh
    nxt = env.step(out.set(keys.ACTION, torch.zeros(4, env.team_size, 3)))["next"]
    assert torch.equal(nxt[keys.AGENT_POSITION][kept], before[keys.AGENT_POSITION][kept])
    assert torch.all(nxt[keys.AGENT_POSITION][fresh] == CENTRE)
    assert torch.equal(nxt[keys.ORE_STAGE][:, 0], torch.tensor([0, 2, 0, 2]))
    assert torch.equal(nxt[keys.CLASS_FITNESS][kept], before[keys.CLASS_FITNESS][kept])
    assert torch.all(nxt[keys.CLASS_FITNESS][fresh] == 0)


def test_maybe_reset_resets_done_rows_only(centred):
    env, td = _progressed_cm_env(centred)
    before = td.clone()
    td.set(keys.DONE, torch.tensor([[False], [True], [False], [False]]))
    out = env.maybe_reset(td)
    kept = torch.tensor([True, False, True, True])
    assert torch.equal(env.state["step_count"], torch.tensor([2, 0, 2, 2]))
    for key in (*keys.STATE_KEYS, keys.CLASS_FITNESS, keys.TEAM_FITNESS, keys.OBSERVATION):
        assert torch.equal(out.get(key)[kept], before.get(key)[kept]), key
    assert torch.all(out[keys.ORE_STAGE][1] == 0)
    assert torch.all(out[keys.CLASS_FITNESS][1] == 0)
    assert torch.all(out[keys.AGENT_POSITION][1] == CENTRE)
    # the state in td was not taken as overrides: the done row got its own fresh draw
    assert torch.equal(env.state["position"], out[keys.AGENT_POSITION])
    assert torch.equal(env.state["ore_stage"], out[keys.ORE_STAGE])


def test_partial_reset_step_count_drives_truncation(override_td, action_sequence):
    env = make_env("cooperative_mining", num_envs=2, seed=0)
    td = env.reset()
    actions = action_sequence(env, 53, seed=1)
    first_truncation = {}
    for t in range(53):
        td = env.step(td.set(keys.ACTION, actions[t]))
        for row in (0, 1):
            if td["next", keys.TRUNCATED][row, 0]:
                first_truncation.setdefault(row, t + 1)
        td = step_mdp(td)
        if t + 1 == 3:  # reset row 0 only, after 3 steps
            env.reset(override_td(env, {}, reset=[True, False]))
    assert first_truncation[1] == 50  # row 1 never reset: 50 steps since the first reset
    assert first_truncation[0] == 53  # row 0 restarted its count at step 3


def test_overrides_only_at_reset_rows(override_td, centred):
    env, td = _progressed_cm_env(centred)
    mask = torch.tensor([True, False, False, True])
    overrides = override_td(
        env,
        {
            keys.ORE_STAGE: torch.ones(4, env.num_ores, dtype=torch.long),
            keys.AGENT_CLASS: torch.zeros(4, env.team_size, dtype=torch.long),
        },
        reset=mask,
    )
    env.reset(overrides)
    st = env.state
    assert torch.all(st["ore_stage"][mask] == 1)
    assert torch.all(st["ore_stage"][~mask] == 2)
    assert torch.all(st["class"][mask] == 0)
    default = torch.arange(env.team_size) % 3
    assert torch.equal(st["class"][~mask], default.expand(2, -1))
    # what the next step reports (no move, no fire) agrees
    nxt = env.step(td.set(keys.ACTION, torch.zeros(4, env.team_size, 3)))["next"]
    assert torch.equal(nxt[keys.ORE_STAGE][:, 0], torch.tensor([1, 2, 2, 1]))
    assert torch.equal(nxt[keys.AGENT_CLASS][~mask], default.expand(2, -1))
    assert torch.equal(nxt[keys.CLASS_FITNESS][~mask], torch.tensor([[4.0, 4.0, 0.0]]).expand(2, -1))
    assert torch.all(nxt[keys.CLASS_FITNESS][mask] == 0)


def test_partial_reset_output_matches_state_at_kept_rows(override_td):
    env = make_env("common_interest_mining", num_envs=2, seed=0)
    before = env.reset()
    overrides = override_td(env, {keys.ORE_KIND: torch.zeros(2, env.num_ores, dtype=torch.long)}, reset=[True, False])
    out = env.reset(overrides)
    assert torch.equal(out[keys.ORE_KIND][1], before[keys.ORE_KIND][1])
    assert torch.equal(out[keys.ORE_VALUE][1], before[keys.ORE_VALUE][1])


def test_overrides_apply_to_that_reset_only(preset, override_td):
    env = make_env(preset, num_envs=3, seed=0)
    position = torch.full((3, env.team_size, 2), 10.0)
    radius = torch.full((3, env.team_size), 9.5)
    out = env.reset(
        override_td(
            env,
            {
                keys.AGENT_CLASS: torch.zeros(3, env.team_size, dtype=torch.long),
                keys.AGENT_POSITION: position,
                keys.OBSERVATION_RADIUS: radius,
            },
        )
    )
    assert torch.all(out[keys.AGENT_CLASS] == 0)
    assert torch.equal(out[keys.AGENT_POSITION], position)
    assert torch.equal(out[keys.OBSERVATION_RADIUS], radius)
    plain = env.reset()
    assert torch.equal(plain[keys.AGENT_CLASS], (torch.arange(env.team_size) % 3).expand(3, -1))
    assert not torch.any(plain[keys.AGENT_POSITION] == 10.0)
    lo, hi = env.config.observation_radius_range
    r = plain[keys.OBSERVATION_RADIUS]
    assert torch.all((r >= lo) & (r <= hi)) and not torch.all(r == 9.5)


def test_ore_overrides_and_stage_override(preset, override_td):
    env = make_env(preset, num_envs=2, seed=0)
    K = env.num_ores
    ore_pos = torch.linspace(5.0, 95.0, 2 * K * 2).reshape(2, K, 2)
    stage = torch.full((2, K), env.config.num_stages, dtype=torch.long)  # everything refined
    out = env.reset(override_td(env, {keys.ORE_POSITION: ore_pos, keys.ORE_STAGE: stage}))
    assert torch.equal(out[keys.ORE_POSITION], ore_pos)
    assert torch.equal(out[keys.ORE_STAGE], stage)
    assert torch.all(out[keys.TEAM_FITNESS] == 1.0)


def test_kind_override_without_value_uses_preset_values(override_td):
    env = make_env("common_interest_mining", num_envs=2, seed=0)
    kinds = torch.tensor([[0, 1, 2, 2, 1, 0], [2, 2, 2, 2, 2, 2]])
    out = env.reset(override_td(env, {keys.ORE_KIND: kinds}))
    assert torch.equal(out[keys.ORE_KIND], kinds)
    assert torch.equal(out[keys.ORE_VALUE], torch.tensor([[5.0, 5, 20, 20, 5, 5], [20.0] * 6]))
    # with the value given as well, the given value wins
    values = torch.arange(1.0, 13.0).reshape(2, 6)
    out = env.reset(override_td(env, {keys.ORE_KIND: kinds, keys.ORE_VALUE: values}))
    assert torch.equal(out[keys.ORE_VALUE], values)
    # and a plain reset is back to the shared map's own values
    plain = env.reset()
    assert torch.equal(plain[keys.ORE_VALUE], torch.tensor([5.0, 5.0, 20.0])[plain[keys.ORE_KIND]])


def test_team_lacking_a_class_is_legal(preset, override_td, centred, fire_policy):
    env = make_env(preset, num_envs=2, seed=0, **centred)
    td = env.reset(override_td(env, {keys.AGENT_CLASS: torch.zeros(2, env.team_size, dtype=torch.long)}))
    assert torch.all(td[keys.AGENT_CLASS] == 0)
    for _ in range(4):
        td = step_mdp(env.step(fire_policy(td)))
    # class 0 acts on fresh ores only: no ore gets past stage 1, nothing is refined
    assert torch.all(td[keys.ORE_STAGE] <= 1)
    assert torch.all(td[keys.TEAM_FITNESS] == 0)
    assert torch.all(td[keys.CLASS_FITNESS][:, 1:] == 0)
    assert torch.all(td[keys.CLASS_FITNESS][:, 0] > 0)


# ---------------------------------------------------------------------------------------------- truncation
def test_rollout_auto_resets_at_truncation(preset):
    env = make_env(preset, num_envs=3, seed=0)
    td = env.rollout(max_steps=60, break_when_any_done=False)
    assert td.batch_size == (3, 60)
    truncated = td["next", keys.TRUNCATED].squeeze(-1)
    done = td["next", keys.DONE].squeeze(-1)
    assert truncated[:, 49].all()
    assert truncated.sum().item() == 3  # exactly once per row, at step 50
    assert torch.equal(done, truncated | td["next", keys.TERMINATED].squeeze(-1))
    # the frame after the truncation starts a fresh episode: class fitness zero, step count restarted
    assert torch.all(td[keys.CLASS_FITNESS][:, 50] == 0)
    assert torch.all(td[keys.ORE_STAGE][:, 50] == 0)
    assert torch.equal(env.state["step_count"], torch.full((3,), 10))


# ---------------------------------------------------------------------------------------------- integrations
def test_collector_random_policy(preset):
    env = make_env(preset, num_envs=4, seed=0)
    frames_per_batch, total = 4 * 10, 4 * 30
    collector = Collector(
        env, policy=None, frames_per_batch=frames_per_batch, total_frames=total, auto_register_policy_transforms=False
    )
    seen, batches = 0, 0
    try:
        for batch in collector:
            batches += 1
            seen += batch.numel()
            assert batch.batch_size == (4, 10)
            action = batch[keys.ACTION]
            assert action.shape == (4, 10, env.team_size, 3)
            assert action.abs().max() <= 1.0
            assert batch["next"][keys.OBSERVATION].shape == (4, 10, env.team_size, OBS_DIM[preset])
            for key in keys.STATE_KEYS:
                assert key in batch.keys(True) and ("next", *key) in batch.keys(True), key
    finally:
        collector.shutdown()
    assert batches == 3
    assert seen == total


def test_collector_rewards_sum_to_fitness(preset, centred, fire_policy):
    stages = NUM_STAGES[preset]
    episodes, B = 3, 4
    T = episodes * stages
    # agent_reward="team": the default RewardSum (on the env's one reward key) sums the team reward per agent
    env = TransformedEnv(make_env(preset, num_envs=B, seed=0, agent_reward="team", **centred), RewardSum())
    collector = Collector(
        env, fire_policy, frames_per_batch=B * T, total_frames=2 * B * T, auto_register_policy_transforms=False
    )
    batches = 0
    try:
        for batch in collector:
            batches += 1
            assert batch.batch_size == (B, T)
            nxt = batch["next"]
            reward = nxt[keys.TEAM_REWARD].squeeze(-1)
            terminated = nxt[keys.TERMINATED].squeeze(-1)
            # every `stages` steps all ores are refined: phi = 1 per episode, rewards sum to it
            assert torch.equal(terminated.sum(-1), torch.full((B,), episodes))
            assert torch.allclose(reward.sum(-1), torch.full((B,), float(episodes)))
            assert torch.all(nxt[keys.TEAM_FITNESS].squeeze(-1)[terminated] == 1.0)
            S = env.base_env.n_agents
            fitness = nxt[keys.TEAM_FITNESS].unsqueeze(-2).expand(B, T, S, 1)
            assert torch.allclose(nxt[keys.AGENTS]["episode_reward"], fitness)
    finally:
        collector.shutdown()
    assert batches == 2


def test_serial_env(preset, centred, fire_policy):
    factory = functools.partial(make_env, preset, num_envs=3, **centred)
    env = SerialEnv(2, factory)
    try:
        env.set_seed(0)
        assert env.batch_size == (2, 3)
        check_env_specs(env, seed=0)
        td = env.rollout(NUM_STAGES[preset], fire_policy)
        assert td.batch_size == (2, 3, NUM_STAGES[preset])
        assert td["next"][keys.OBSERVATION].shape == (2, 3, NUM_STAGES[preset], 12, OBS_DIM[preset])
        assert torch.allclose(td["next", keys.TEAM_REWARD].sum(-2), torch.ones(2, 3, 1))
        assert torch.all(td["next", keys.TERMINATED][..., -1, :])
        assert torch.all(td["next"][keys.TEAM_FITNESS][..., -1, :] == 1.0)
    finally:
        env.close()


def test_serial_env_sub_envs_draw_own_maps(preset):
    env = SerialEnv(2, functools.partial(make_env, preset, num_envs=3))
    try:
        env.set_seed(0)
        ore = env.reset()[keys.ORE_POSITION]  # (2, 3, K, 2)
        assert ore.shape[:2] == (2, 3)
        assert torch.equal(ore[0, 0], ore[0, 2]) and torch.equal(ore[1, 0], ore[1, 2])
        assert not torch.allclose(ore[0], ore[1])
    finally:
        env.close()


def _episode_cumsum(reward: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
    """Running sum of ``reward`` (B, T, ...) over time, restarted after every ``done`` (B, T, 1)."""
    out = torch.zeros_like(reward)
    acc = torch.zeros_like(reward[:, 0])
    for t in range(reward.shape[1]):
        acc = acc + reward[:, t]
        out[:, t] = acc
        keep = (~done[:, t]).reshape(done.shape[0], *([1] * (acc.dim() - 1)))
        acc = acc * keep
    return out


class _JitterFire(torch.nn.Module):
    """Seeded random policy: small random moves, each agent fires with probability 0.7."""

    def __init__(self, seed: int) -> None:
        super().__init__()
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        shape = (*observation.shape[:-1], 3)
        action = (torch.rand(shape, generator=self.gen) - 0.5) * 0.4
        action[..., 2] = torch.rand(shape[:-1], generator=self.gen) - 0.3
        return action


def test_random_policy_rollout(preset):
    env = make_env(preset, num_envs=3, seed=0)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        td = env.rollout(5, RandomPolicy(env.full_action_spec))
    assert td.batch_size == (3, 5)
    assert td[keys.ACTION].abs().max() <= 1.0
    assert not torch.equal(td["next"][keys.AGENT_POSITION][:, 0], td[keys.AGENT_POSITION][:, 0])


def test_reward_sum_transform(preset, centred):
    base = make_env(preset, num_envs=6, seed=0, **centred)
    env = TransformedEnv(base, RewardSum())
    policy = TensorDictModule(_JitterFire(seed=0), in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION])
    td = env.rollout(20, policy, break_when_any_done=False)
    assert td.batch_size == (6, 20)
    nxt = td["next"]
    assert "episode_reward" not in nxt.keys()  # one reward key, ("agents", "reward"): nothing at the root
    done = nxt[keys.DONE]
    reward = nxt[keys.TEAM_REWARD]
    # summed team reward is phi so far (phi at a default reset is 0)
    assert torch.allclose(_episode_cumsum(reward, done), nxt[keys.TEAM_FITNESS], atol=1e-6)
    agent_sum = nxt[keys.AGENTS]["episode_reward"]
    assert torch.allclose(agent_sum, _episode_cumsum(nxt[keys.AGENT_REWARD], done), atol=1e-5)
    # the jittering agents on centred ores refine some ores, so the check is not vacuous
    assert reward.sum() > 0
    assert nxt[keys.TEAM_FITNESS].max() > 0
    assert torch.any(nxt[keys.AGENT_REWARD] > 0)


# ---------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "make_action, match",
    [
        (lambda s: torch.full(s, float("nan")), "action"),
        (lambda s: torch.full(s, float("inf")), "action"),
        (lambda s: torch.zeros(s).index_fill_(0, torch.tensor([1]), float("-inf")), "action"),
        (lambda s: torch.zeros(s[0], s[1], 2), "action"),
        (lambda s: torch.zeros(s, dtype=torch.long), "action"),
        (lambda s: torch.zeros(s, dtype=torch.int32), "action"),
    ],
    ids=["nan", "inf", "neg-inf-one-row", "shape-last", "int64", "int32"],
)
def test_bad_actions_raise(preset, make_action, match):
    env = make_env(preset, num_envs=2, seed=0)
    td = env.reset()
    action = make_action(tuple(env.full_action_spec[keys.ACTION].shape))
    with pytest.raises((ValueError, TypeError), match=match):
        env.step(td.set(keys.ACTION, action))


@pytest.mark.parametrize(
    "problem, key, value, match",
    [
        ("cooperative_mining", keys.AGENT_CLASS, 3, "class"),
        ("cooperative_mining", keys.AGENT_CLASS, -1, "class"),
        ("common_interest_mining", keys.AGENT_CLASS, 7, "class"),
        ("cooperative_mining", keys.ORE_KIND, 1, "kind"),
        ("common_interest_mining", keys.ORE_KIND, 3, "kind"),
        ("common_interest_mining", keys.ORE_KIND, -1, "kind"),
        ("cooperative_mining", keys.ORE_STAGE, 4, "stage"),
        ("common_interest_mining", keys.ORE_STAGE, 3, "stage"),
        ("cooperative_mining", keys.ORE_STAGE, -1, "stage"),
    ],
)
def test_bad_reset_overrides_raise(override_td, problem, key, value, match):
    env = make_env(problem, num_envs=2, seed=0)
    n = env.team_size if key[0] == keys.AGENTS else env.num_ores
    tensor = torch.zeros(2, n, dtype=torch.long)
    tensor[1, -1] = value  # one bad entry is enough
    with pytest.raises((ValueError, TypeError), match=match):
        env.reset(override_td(env, {key: tensor}))


def test_float_class_override_raises(override_td):
    env = make_env("cooperative_mining", num_envs=1, seed=0)
    with pytest.raises(TypeError, match="class"):
        env.reset(override_td(env, {keys.AGENT_CLASS: torch.zeros(1, env.team_size)}))


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"coupling": 0}, "coupling"),
        ({"coupling": -2}, "coupling"),
        ({"coupling": 3, "team_size": 2}, "team_size"),
        ({"coupling": 6, "team_size": 5}, "team_size"),
        ({"interaction_radius": 0.0}, "interaction_radius"),
        ({"interaction_radius": -1.0}, "interaction_radius"),
        ({"observation_radius_range": (0.0, 12.0)}, "observation_radius_range"),
        ({"observation_radius_range": (-1.0, 12.0)}, "observation_radius_range"),
        ({"bogus_field": 1}, "bogus_field"),
    ],
)
@pytest.mark.parametrize("build", ["make_env", "preset_cm", "preset_cim"])
def test_bad_config_raises(build, overrides, match):
    with pytest.raises((ValueError, TypeError), match=match):
        if build == "make_env":
            make_env("cooperative_mining", num_envs=1, seed=0, **overrides)
        elif build == "preset_cm":
            MiningConfig.cooperative(**overrides)
        else:
            MiningConfig.common_interest(**overrides)


def test_wrong_slot_count_action_raises(preset):
    env = make_env(preset, num_envs=2, seed=0)
    action = torch.zeros(2, env.team_size + 1, 3)
    td = TensorDict({keys.AGENTS: TensorDict({"action": action}, batch_size=[2])}, batch_size=[2])
    with pytest.raises((ValueError, TypeError), match="action"):
        env.step(td)


def test_unknown_preset_name_raises():
    with pytest.raises(ValueError, match="no_such_mining"):
        make_env("no_such_mining", num_envs=1)


def test_bad_env_construction_raises():
    with pytest.raises(TypeError, match="MiningConfig"):
        MiningEnv({"coupling": 3})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="num_envs"):
        MiningEnv(MiningConfig.cooperative(), num_envs=0)


def test_out_of_range_actions_are_clipped(preset, centred):
    env = make_env(preset, num_envs=2, seed=0, **centred)
    td = env.reset()
    assert torch.all(td[keys.AGENT_POSITION] == CENTRE)
    action = torch.zeros(2, env.team_size, 3)
    action[..., 0] = 5.0
    action[..., 1] = -5.0
    action[..., 2] = 7.0
    nxt = env.step(td.set(keys.ACTION, action))["next"]
    speed = env.config.max_speed
    delta = nxt[keys.AGENT_POSITION] - CENTRE
    assert torch.allclose(delta[..., 0], torch.full_like(delta[..., 0], speed))
    assert torch.allclose(delta[..., 1], torch.full_like(delta[..., 1], -speed))
    # a finite action of 5 is the same as an action of 1
    env2 = make_env(preset, num_envs=2, seed=0, **centred)
    td2 = env2.reset()
    nxt2 = env2.step(td2.set(keys.ACTION, action.clamp(-1.0, 1.0)))["next"]
    assert _equal_tds(nxt.exclude(keys.ACTION), nxt2.exclude(keys.ACTION))


def test_positions_clipped_to_world(preset, override_td):
    env = make_env(preset, num_envs=1, seed=0)
    w = env.config.world_size
    position = torch.tensor([[w - 0.5, 0.5]]).expand(1, env.team_size, 2).clone()
    td = env.reset(override_td(env, {keys.AGENT_POSITION: position}))
    action = torch.zeros(1, env.team_size, 3)
    action[..., 0], action[..., 1] = 1.0, -1.0
    nxt = env.step(td.set(keys.ACTION, action))["next"]
    assert torch.all(nxt[keys.AGENT_POSITION][..., 0] == w)
    assert torch.all(nxt[keys.AGENT_POSITION][..., 1] == 0.0)
