"""evaluate_teams and the experience stores against the env's own rollout."""

from __future__ import annotations

import pytest
import torch

from daim_torchrl import keys, rollout
from daim_torchrl.buffers import ClassReplayBuffers, EpisodeStore, ReplayConfig
from daim_torchrl.envs import make_env
from daim_torchrl.policies import ActorConfig, PolicyPool, TeamActor, gather_slots
from daim_torchrl.policies.module_pool import ModulePool
from daim_torchrl.rollout import evaluate_learners, evaluate_teams, render_team
from daim_torchrl.teams import TeamBatch


def pools_for(env, n=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    pools = [PolicyPool(ActorConfig(obs_dim=env.config.obs_dim, hidden_dim=16), n, generator=g) for _ in range(3)]
    for p in pools:
        p.init_random(n)
    return pools


def default_teams(env, num_teams, seed=1):
    classes = torch.tensor(env.config.default_classes).expand(num_teams, -1).clone()
    ids = torch.randint(6, classes.shape, generator=torch.Generator().manual_seed(seed))
    return TeamBatch(classes, ids)


@pytest.fixture(params=["cooperative_mining", "common_interest_mining"])
def name(request):
    return request.param


def test_matches_env_rollout(name):
    """Same seed, same teams: evaluate_teams sees exactly what env.rollout with the same policies sees."""
    B = 5
    env_a = make_env(name, num_envs=B, seed=3, coupling=1, team_size=6)
    env_b = make_env(name, num_envs=B, seed=3, coupling=1, team_size=6)
    pools = pools_for(env_a)
    teams = default_teams(env_a, B)
    out = evaluate_teams(env_a, pools, teams)
    ref = env_b.rollout(50, TeamActor(pools, teams.classes, teams.policy_ids), break_when_any_done=False)

    done = ref["next", keys.DONE].squeeze(-1)  # (B, T)
    first = done.float().argmax(1)
    length = first + 1
    assert torch.equal(out[keys.FRAMES], length)
    phi_ref = ref["next"][keys.TEAM_FITNESS].squeeze(-1).gather(1, first[:, None]).squeeze(1)
    assert torch.allclose(out[keys.PHI], phi_ref)
    traj = out[keys.TRAJECTORIES][:, 0]  # (B, S, T)
    valid = traj[keys.VALID]
    t = torch.arange(50)
    assert torch.equal(valid, (t[None, :] < length[:, None]).unsqueeze(1).expand_as(valid))
    for key, ref_key in [
        (keys.OBSERVATION, keys.OBSERVATION),
        (keys.ACTION, keys.ACTION),
        (keys.NEXT_OBSERVATION, keys.NEXT_OBSERVATION),
        (keys.NEXT_AGENT_REWARD, keys.NEXT_AGENT_REWARD),
    ]:
        mine = traj[key].transpose(1, 2)[valid[:, 0]]
        theirs = ref[ref_key][valid[:, 0]]
        assert torch.allclose(mine, theirs), key


@pytest.mark.slow
def test_compiled_rollout_matches_eager():
    """compile_policies with a compile_rules env: the same episodes to float tolerance."""
    name = "common_interest_mining"
    env_a = make_env(name, num_envs=4, seed=3, coupling=1, team_size=6)
    env_b = make_env(name, num_envs=4, seed=3, coupling=1, team_size=6, compile_rules=True)
    pools = pools_for(env_a)
    teams = default_teams(env_a, 4)
    a = evaluate_teams(env_a, pools, teams)
    b = evaluate_teams(env_b, pools, teams, compile_policies=True)
    assert torch.equal(a[keys.FRAMES], b[keys.FRAMES])
    torch.testing.assert_close(b[keys.PHI], a[keys.PHI])
    torch.testing.assert_close(b[keys.TRAJECTORIES], a[keys.TRAJECTORIES], rtol=1e-4, atol=1e-5)


def test_class_fitness_and_episode_averaging():
    env = make_env("cooperative_mining", num_envs=6, seed=0)
    pools = pools_for(env)
    teams = default_teams(env, 3)
    out = evaluate_teams(env, pools, teams, episodes_per_team=2)
    assert out[keys.TRAJECTORIES].batch_size == torch.Size([3, 2, env.team_size, 50])
    assert torch.allclose(out[keys.PHI], out["phi_episodes"].mean(1))
    assert torch.all(out[keys.FRAMES] == 100)  # random nets never finish CM: 2 x 50 steps


def test_chunking_and_padding():
    env = make_env("common_interest_mining", num_envs=4, seed=0)
    pools = pools_for(env)
    teams = default_teams(env, 10)
    out = evaluate_teams(env, pools, teams)
    assert out.batch_size == torch.Size([10])
    assert torch.equal(out[keys.POLICY_ID], teams.policy_ids)
    assert torch.equal(out[keys.TRAJECTORIES][keys.POLICY_ID][:, 0, :, 0], teams.policy_ids)
    assert int(out[keys.FRAMES].sum()) == 10 * 50


def test_classes_of_teams_are_applied():
    env = make_env("common_interest_mining", num_envs=3, seed=0)
    pools = pools_for(env)
    classes = torch.tensor([[0] * 12, [1] * 12, [2, 1] * 6])
    teams = TeamBatch(classes, torch.zeros(3, 12, dtype=torch.long))
    out = evaluate_teams(env, pools, teams)
    assert torch.equal(out[keys.TRAJECTORIES][keys.AGENT_CLASS][:, 0, :, 0], classes)


def test_bad_input():
    env = make_env("common_interest_mining", num_envs=2, seed=0)
    pools = pools_for(env)
    with pytest.raises(ValueError, match="team_size"):
        evaluate_teams(env, pools, TeamBatch(torch.zeros(2, 5, dtype=torch.long), torch.zeros(2, 5, dtype=torch.long)))
    with pytest.raises(ValueError, match="policy 9"):
        teams = default_teams(env, 2)
        evaluate_teams(env, pools, TeamBatch(teams.classes, teams.policy_ids.index_fill(1, torch.tensor([0]), 9)))
    with pytest.raises(ValueError, match="no pool"):
        evaluate_teams(env, pools[:2], default_teams(env, 2))
    with pytest.raises(ValueError, match="episodes_per_team"):
        evaluate_teams(env, pools, default_teams(env, 2), episodes_per_team=0)
    cm_pools = pools_for(make_env("cooperative_mining"))
    with pytest.raises(ValueError, match="obs"):
        evaluate_teams(env, cm_pools, default_teams(env, 2))


def test_replay_buffers_hold_exactly_the_valid_class_transitions():
    env = make_env("cooperative_mining", num_envs=4, seed=0, coupling=1, team_size=6)
    pools = pools_for(env)
    out = evaluate_teams(env, pools, default_teams(env, 4))
    traj = out[keys.TRAJECTORIES]
    buffers = ClassReplayBuffers(3, ReplayConfig(capacity=10_000, batch_size=7))
    added = buffers.extend(traj)
    for cls in range(3):
        mask = traj[keys.VALID] & (traj[keys.AGENT_CLASS] == cls)
        assert added[cls] == int(mask.sum()) == len(buffers[cls])
        stored = buffers[cls][: len(buffers[cls])]
        assert torch.equal(stored[keys.OBSERVATION], traj[keys.OBSERVATION][mask])
        assert torch.equal(stored[keys.NEXT_AGENT_REWARD], traj[keys.NEXT_AGENT_REWARD][mask])
        assert torch.equal(stored[keys.NEXT_DONE], traj[keys.NEXT_DONE][mask])
    batch = buffers[0].sample()
    assert batch.batch_size == torch.Size([7])


def test_replay_buffer_is_cyclic_and_seeded():
    env = make_env("cooperative_mining", num_envs=2, seed=0)
    out = evaluate_teams(env, pools_for(env), default_teams(env, 2))
    a = ClassReplayBuffers(3, ReplayConfig(capacity=50, batch_size=5), seed=1)
    b = ClassReplayBuffers(3, ReplayConfig(capacity=50, batch_size=5), seed=1)
    for bufs in (a, b):
        bufs.extend(out[keys.TRAJECTORIES])
    assert len(a[0]) == 50  # 2 teams x 4 rovers x 50 steps = 400 rows, capacity 50
    assert torch.equal(a[0].sample()[keys.OBSERVATION], b[0].sample()[keys.OBSERVATION])


def test_episode_store_keeps_whole_episodes_per_policy():
    env = make_env("common_interest_mining", num_envs=3, seed=0)
    pools = pools_for(env)
    teams = default_teams(env, 3)
    out = evaluate_teams(env, pools, teams)
    store = EpisodeStore(3, ReplayConfig(episode_capacity=100))
    uid = teams.policy_ids * 10 + teams.classes  # any per-slot tag
    added = store.extend(out[keys.TRAJECTORIES], policy_uid=uid.unsqueeze(1))
    assert added == [12, 12, 12]  # 3 teams x 4 slots per class
    episodes = store.episodes(1)
    assert episodes.batch_size == torch.Size([12, 50])
    slot = 1  # slot 1 is a class-1 agent of team 0
    wanted = uid[0, slot].reshape(1)
    mine = store.episodes(1, wanted)
    expected = out[keys.TRAJECTORIES][keys.OBSERVATION][:, 0][teams.classes == 1][uid[teams.classes == 1] == wanted]
    assert torch.equal(mine[keys.OBSERVATION], expected)
    with pytest.raises(ValueError, match="no episodes"):
        EpisodeStore(3).episodes(0)


def test_action_noise_only_on_the_noise_slots_with_its_std():
    """Recorded actions minus the policies' actions on the recorded observations: 0 on the other slots; on the
    noise slots, where no clipping happened, N(0, sigma^2). sigma = 0.05 against |a| of about 0.1, so clipping
    is rare; the sample std of n draws is within z = 4.5 of sigma / sqrt(2 n) (normal approximation)."""
    env = make_env("common_interest_mining", num_envs=8, seed=0)
    pools = pools_for(env)
    teams = default_teams(env, 12)
    mask = torch.zeros(12, env.team_size, dtype=torch.bool)
    mask[:, ::2] = True
    sigma = 0.05
    out = evaluate_teams(env, pools, teams, action_noise=sigma, noise_slots=mask, generator=torch.Generator().manual_seed(0))
    traj = out[keys.TRAJECTORIES][:, 0]  # (12, S, T)
    clean = gather_slots(pools, teams.classes, teams.policy_ids)(traj[keys.OBSERVATION].permute(2, 0, 1, 3))  # (T, 12, S, 3)
    diff = traj[keys.ACTION] - clean.permute(1, 2, 0, 3)
    valid = traj[keys.VALID]
    assert torch.allclose(diff[valid & ~mask.unsqueeze(-1)], torch.zeros(()), atol=1e-6)
    noisy = diff[valid & mask.unsqueeze(-1)]  # (n, 3)
    recorded = traj[keys.ACTION][valid & mask.unsqueeze(-1)]
    free = noisy[recorded.abs() < 1.0]
    n = free.numel()
    assert n > 5000
    assert abs(float(free.std()) - sigma) <= 4.5 * sigma / (2 * n) ** 0.5
    assert bool((traj[keys.ACTION].abs() <= 1.0).all())


def test_no_action_noise_is_the_plain_rollout_and_bad_noise_is_refused():
    a, b = (make_env("cooperative_mining", num_envs=4, seed=1) for _ in range(2))
    pools, teams = pools_for(a), default_teams(a, 4)
    plain = evaluate_teams(a, pools, teams)
    zero = evaluate_teams(b, pools, teams, action_noise=0.0, noise_slots=torch.ones(4, a.team_size, dtype=torch.bool))
    assert torch.equal(plain[keys.TRAJECTORIES][keys.ACTION], zero[keys.TRAJECTORIES][keys.ACTION])
    with pytest.raises(ValueError, match="action_noise"):
        evaluate_teams(a, pools, teams, action_noise=-0.1)
    with pytest.raises(ValueError, match="noise_slots"):
        evaluate_teams(a, pools, teams, action_noise=0.1, noise_slots=torch.ones(3, a.team_size, dtype=torch.bool))


def test_random_actions_are_uniform_on_the_noise_slots_only():
    """random_actions=True: the noise slots' actions are U(-1, 1) per component (mean 0, variance 1/3: each
    within z = 4.5 standard errors over n draws, sd of the mean sqrt(1/3 / n), of the variance sqrt(4/45 / n)),
    the other slots act as their policies."""
    env = make_env("cooperative_mining", num_envs=8, seed=0)
    pools = pools_for(env)
    teams = default_teams(env, 8)
    mask = torch.zeros(8, env.team_size, dtype=torch.bool)
    mask[:, :3] = True
    out = evaluate_teams(env, pools, teams, noise_slots=mask, random_actions=True, generator=torch.Generator().manual_seed(1))
    traj = out[keys.TRAJECTORIES][:, 0]
    clean = gather_slots(pools, teams.classes, teams.policy_ids)(traj[keys.OBSERVATION].permute(2, 0, 1, 3)).permute(1, 2, 0, 3)
    valid = traj[keys.VALID]
    assert torch.allclose(traj[keys.ACTION][valid & ~mask.unsqueeze(-1)], clean[valid & ~mask.unsqueeze(-1)], atol=1e-6)
    drawn = traj[keys.ACTION][valid & mask.unsqueeze(-1)].reshape(-1)
    n = drawn.numel()
    assert abs(float(drawn.mean())) <= 4.5 * (1 / 3 / n) ** 0.5
    assert abs(float(drawn.var()) - 1 / 3) <= 4.5 * (4 / 45 / n) ** 0.5


def test_unclipped_noise_is_recorded_and_the_env_clips_it():
    """clip_noise=False records the Gaussian draws as they are (some beyond [-1, 1]) and the env acts on their
    clipped values: the same draws with clip_noise=True give the same episodes and the clipped actions."""
    a, b = (make_env("cooperative_mining", num_envs=4, seed=1) for _ in range(2))
    pools, teams = pools_for(a), default_teams(a, 4)
    loose = evaluate_teams(a, pools, teams, action_noise=1.0, clip_noise=False, generator=torch.Generator().manual_seed(0))
    clipped = evaluate_teams(b, pools, teams, action_noise=1.0, generator=torch.Generator().manual_seed(0))
    raw = loose[keys.TRAJECTORIES][keys.ACTION]
    assert bool((raw.abs() > 1.0).any())
    assert torch.equal(raw.clamp(-1.0, 1.0), clipped[keys.TRAJECTORIES][keys.ACTION])
    assert torch.equal(loose[keys.TRAJECTORIES][keys.OBSERVATION], clipped[keys.TRAJECTORIES][keys.OBSERVATION])
    assert torch.equal(loose[keys.PHI], clipped[keys.PHI])


# ---------------------------------------------------------------------------------------------------- observation size
def module_pools(in_features: int, n: int = 2) -> list[ModulePool]:
    net = torch.nn.Sequential(torch.nn.Linear(in_features, 8), torch.nn.Tanh(), torch.nn.Linear(8, 3), torch.nn.Tanh())
    pools = [ModulePool(net, n, generator=torch.Generator().manual_seed(c)) for c in range(3)]
    for pool in pools:
        pool.init_random(n)
    return pools


@pytest.mark.parametrize("kind", ["PolicyPool", "ModulePool"])
def test_a_policy_of_the_wrong_input_size_is_refused_before_any_step_naming_both_sizes(kind, monkeypatch):
    """Issue 28: not a bmm shape error from inside the rollout, but the pool's input size and the env's
    observation size, from every entry point that runs policies on an env."""
    env = make_env("common_interest_mining", num_envs=2, seed=0)  # observations of size 24
    cm = make_env("cooperative_mining")  # 16
    pools = pools_for(cm) if kind == "PolicyPool" else module_pools(cm.config.obs_dim)

    def no_step(*args, **kwargs):
        raise AssertionError("the observation size must be checked before the rollout runs a policy")

    monkeypatch.setattr(rollout, "_run_episode", no_step)
    monkeypatch.setattr(rollout, "gather_slots", no_step)
    composition = torch.tensor(env.config.default_classes)
    one = make_env("common_interest_mining", num_envs=1, seed=0)
    entry_points = {
        "evaluate_teams": lambda: evaluate_teams(env, pools, default_teams(env, 2)),
        "evaluate_learners": lambda: evaluate_learners(env, pools, [p.get_flat(0)[0] for p in pools], composition, 2),
        "render_team": lambda: render_team(one, pools, default_teams(one, 1)[:1]),
    }
    for name, call in entry_points.items():
        with pytest.raises(ValueError) as err:
            call()
        message = str(err.value)
        assert "pools[0] takes observations of size 16" in message, (name, message)
        assert "observation ('agents', 'observation') has size 24" in message and "obs_dim=24" in message, name


def test_a_module_whose_shapes_do_not_say_its_input_size_is_not_refused():
    """The check reads shapes only; a module that does not start with a Linear is left to run (no false alarm
    from a head registered before the body)."""

    class HeadFirst(torch.nn.Module):
        def __init__(self, obs_dim: int) -> None:
            super().__init__()
            self.head = torch.nn.Linear(8, 3)  # registered first, not the input layer
            self.body = torch.nn.Linear(obs_dim, 8)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.head(self.body(x).tanh()).tanh()

    env = make_env("common_interest_mining", num_envs=2, seed=0)
    pools = [ModulePool(HeadFirst(env.config.obs_dim), 2, generator=torch.Generator().manual_seed(c)) for c in range(3)]
    for pool in pools:
        pool.init_random(2)
    teams = TeamBatch(default_teams(env, 2).classes, torch.zeros(2, 12, dtype=torch.long))
    out = evaluate_teams(env, pools, teams, record_trajectories=False)
    assert out[keys.PHI].shape == (2,)
    rollout.check_observation_size(env, pools)  # returns: nothing to compare
    with pytest.raises(ValueError, match="size 16"):
        rollout.check_observation_size(env, [*pools[:2], module_pools(16)[2]])  # a Sequential of a Linear: read
