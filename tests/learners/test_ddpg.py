"""Tests of :mod:`daim_torchrl.learners.ddpg`: DDPG learns the rovers' dense reward, and the learner's contracts.

The learning test is a tiny DDPG loop on cooperative mining (coupling 3, 12 slots, 4 rovers per team): class 0
(rovers) is trained, classes 1 and 2 are scripted by ``HeuristicTeam(cfg, classes=(1, 2))``. Each round collects
one episode of 64 teams, half of them with the learner's actor plus Gaussian noise for the rovers, half with
uniform random rover actions (the mix of a DDPG policy and random policies that the mainland replays), then takes
``UPDATES_PER_ROUND`` minibatch steps. The actor is evaluated without noise, on the same spawns before and after.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

from daim_torchrl import keys
from daim_torchrl.buffers import LEARNER_KEYS
from daim_torchrl.envs import make_env
from daim_torchrl.envs.heuristics import HeuristicTeam
from daim_torchrl.learners import DDPGConfig, DDPGLearner
from daim_torchrl.policies import ActorConfig, PolicyPool, module_to_flat

OBS_DIM = 16
TRAINED_CLASS = 0  # rovers
COUPLING = 3
NUM_ENVS = 64
ROUNDS = 8
UPDATES_PER_ROUND = 150
NOISE_STD = 0.3
#: Required gain of the trained actor's mean dense reward over the initial actor's, on a [0, 1] scale.
LEARNING_MARGIN = 0.25


# ---------------------------------------------------------------------------------------------- helpers
@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Nets of 3x64 units run fastest on one thread; more threads only contend on a shared CPU."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def make_buffer(
    rows: TensorDict | None = None, *, batch_size: int = 32, seed: int = 0
) -> TensorDictReplayBuffer:
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(100_000), sampler=RandomSampler(), batch_size=batch_size
    )
    buffer.set_rng(torch.Generator().manual_seed(seed))
    if rows is not None:
        buffer.extend(rows)
    return buffer


def random_rows(n: int, *, seed: int = 0, obs_dim: int = OBS_DIM) -> TensorDict:
    """``n`` replay rows with the layout of ``ClassReplayBuffers`` (batch ``(n,)``)."""
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            keys.OBSERVATION: torch.rand(n, obs_dim, generator=gen),
            keys.ACTION: torch.rand(n, 3, generator=gen) * 2 - 1,
            keys.NEXT_OBSERVATION: torch.rand(n, obs_dim, generator=gen),
            keys.NEXT_AGENT_REWARD: torch.rand(n, 1, generator=gen),
            keys.NEXT_DONE: torch.zeros(n, 1, dtype=torch.bool),
            keys.NEXT_TERMINATED: torch.zeros(n, 1, dtype=torch.bool),
        },
        batch_size=[n],
    )


def make_learner(seed: int = 0, **cfg) -> DDPGLearner:
    return DDPGLearner(ActorConfig(obs_dim=OBS_DIM), DDPGConfig(**cfg), seed=seed)


def target_actor_flat(learner: DDPGLearner) -> torch.Tensor:
    return torch.cat([p.reshape(-1) for p in learner.loss.target_actor_network_params.values(True, True)])


def critic_flats(learner: DDPGLearner) -> tuple[torch.Tensor, torch.Tensor]:
    online = torch.cat([p.reshape(-1) for p in learner.loss.value_network_params.values(True, True)])
    target = torch.cat([p.reshape(-1) for p in learner.loss.target_value_network_params.values(True, True)])
    return online.detach(), target


class ScriptedBuffer:
    """Serves the given batches in order (lets a test put a bad batch at a known update step)."""

    def __init__(self, batches: list[TensorDict]) -> None:
        self.batches = list(batches)

    def __len__(self) -> int:
        return sum(b.numel() for b in self.batches)

    def sample(self) -> TensorDict:
        return self.batches.pop(0).clone()


@torch.no_grad()
def run_episode(env, others: HeuristicTeam, rover_action, *, record: bool):
    """One episode of every env row. ``rover_action(obs (B, S, obs_dim)) -> (B, S, 3)`` acts for class 0.

    Returns the mean dense reward of the class-0 slots over the valid steps (before the row's episode ended)
    and, if ``record``, their transitions as replay rows (batch ``(N,)``, keys of ``LEARNER_KEYS``).
    """
    td = env.reset()
    B, S = env.num_envs, env.team_size
    mine = td.get(keys.AGENT_CLASS) == TRAINED_CLASS
    alive = torch.ones(B, dtype=torch.bool)
    reward_sum, count, rows = 0.0, 0, []
    for _ in range(env.config.max_steps):
        obs = td.get(keys.OBSERVATION)
        td.set(keys.ACTION, rover_action(obs))
        td = others(td)
        nxt = env.step(td).get(keys.NEXT)
        mask = mine & alive.unsqueeze(-1)
        reward = nxt.get(keys.AGENT_REWARD)
        reward_sum += float(reward.squeeze(-1)[mask].sum())
        count += int(mask.sum())
        if record:
            flags = {
                k: nxt.get(k[1]).unsqueeze(1).expand(B, S, 1) for k in (keys.NEXT_DONE, keys.NEXT_TERMINATED)
            }
            step = {
                keys.OBSERVATION: obs,
                keys.ACTION: td.get(keys.ACTION),
                keys.NEXT_OBSERVATION: nxt.get(keys.OBSERVATION),
                keys.NEXT_AGENT_REWARD: reward,
                **flags,
            }
            rows.append(TensorDict({k: v[mask] for k, v in step.items()}, batch_size=[int(mask.sum())]))
        alive = alive & ~nxt.get(keys.DONE).squeeze(-1)
        td = nxt
        if not bool(alive.any()):
            break
    return reward_sum / count, (torch.cat(rows) if record else None)


def deterministic(learner: DDPGLearner):
    def act(obs: torch.Tensor) -> torch.Tensor:
        return learner.actor(TensorDict({keys.OBSERVATION: obs}, batch_size=obs.shape[:1])).get(keys.ACTION)

    return act


def behaviour(learner: DDPGLearner, gen: torch.Generator):
    """Actor + N(0, NOISE_STD) on the first half of the teams, uniform random rovers on the second half."""

    def act(obs: torch.Tensor) -> torch.Tensor:
        greedy = deterministic(learner)(obs)
        noisy = (greedy + NOISE_STD * torch.randn(greedy.shape, generator=gen)).clamp(-1, 1)
        uniform = torch.rand(greedy.shape, generator=gen) * 2 - 1
        first_half = (torch.arange(obs.shape[0]) < obs.shape[0] // 2).view(-1, 1, 1)
        return torch.where(first_half, noisy, uniform)

    return act


def evaluate(learner: DDPGLearner, env_seed: int) -> float:
    """Mean dense reward of the rovers under the noiseless actor, on the spawns of a fresh seeded env.

    The ore map is drawn from the env seed, so ``env_seed`` must be the training env's seed to evaluate on the
    map the actor was trained on; a fresh env gives the initial and the trained actor the same spawns.
    """
    env = make_env("cooperative_mining", num_envs=NUM_ENVS, seed=env_seed, coupling=COUPLING)
    others = HeuristicTeam(env.config, classes=(1, 2))
    return run_episode(env, others, deterministic(learner), record=False)[0]


# ---------------------------------------------------------------------------------------------- learning
def train(seed: int) -> tuple[float, float]:
    """The loop above on env seed = learner seed = ``seed``: the rovers' mean r_d (initial, trained)."""
    env = make_env("cooperative_mining", num_envs=NUM_ENVS, seed=seed, coupling=COUPLING)
    others = HeuristicTeam(env.config, classes=(1, 2))
    learner = DDPGLearner(ActorConfig(obs_dim=env.config.obs_dim), DDPGConfig(), seed=seed)
    buffer = make_buffer(batch_size=256, seed=seed)
    gen = torch.Generator().manual_seed(seed + 1)
    initial = evaluate(learner, env_seed=seed)
    for _ in range(ROUNDS):
        _, rows = run_episode(env, others, behaviour(learner, gen), record=True)
        assert set(rows.keys(True, True)) == set(LEARNER_KEYS)
        buffer.extend(rows)
        stats = learner.update(buffer, UPDATES_PER_ROUND)
        assert all(torch.isfinite(torch.tensor([stats["loss_actor"], stats["loss_value"]])))
    assert learner.num_updates == ROUNDS * UPDATES_PER_ROUND
    return initial, evaluate(learner, env_seed=seed)


#: Seeds 0..7, all of them, and how many must gain LEARNING_MARGIN. Measured (docs/results.md, "The test at tiny
#: scale"): 6 of 8 do, so each seed passes with p ~ 0.75; P(Binomial(8, 0.75) < 4) = 0.027, while a learner that
#: does not learn (p <= 0.1) reaches 4 of 8 with probability 0.005.
LEARNING_SEEDS = range(8)
MIN_SEEDS_LEARNING = 4


def test_ddpg_learns_rover_dense_reward():
    """The trained rover actor's mean dense reward ends ``LEARNING_MARGIN`` above the initial actor's on at least
    ``MIN_SEEDS_LEARNING`` of the seeds ``LEARNING_SEEDS`` (same spawns before and after)."""
    results = {seed: train(seed) for seed in LEARNING_SEEDS}
    learned = [s for s, (before, after) in results.items() if after > before + LEARNING_MARGIN]
    shown = ", ".join(f"{s}: {a:.3f} -> {b:.3f}" for s, (a, b) in results.items())
    assert len(learned) >= MIN_SEEDS_LEARNING, f"{len(learned)} of {len(results)} seeds learned ({shown})"


# ---------------------------------------------------------------------------------------------- config
def test_config_defaults_are_documented_values():
    cfg = DDPGConfig()
    assert (cfg.gamma, cfg.tau, cfg.actor_lr, cfg.critic_lr) == (0.99, 0.005, 1e-4, 1e-3)
    assert (cfg.critic_hidden_dim, cfg.critic_num_hidden_layers, cfg.grad_clip_norm) == (64, 3, None)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("gamma", 1.0),
        ("gamma", -0.1),
        ("gamma", float("nan")),
        ("tau", 0.0),
        ("tau", 1.5),
        ("actor_lr", 0.0),
        ("critic_lr", -1e-3),
        ("weight_decay", -1.0),
        ("critic_hidden_dim", 0),
        ("critic_num_hidden_layers", 2.0),
        ("loss_function", "huber"),
        ("grad_clip_norm", 0.0),
    ],
)
def test_config_rejects_out_of_range_values(field, value):
    with pytest.raises(ValueError, match=rf"^DDPGConfig\.{field}: must be .+, got "):
        DDPGConfig(**{field: value})


def test_critic_has_three_hidden_relu_layers_on_obs_and_action():
    learner = make_learner()
    linears = [m for m in learner.critic.module.net if isinstance(m, torch.nn.Linear)]
    relus = [m for m in learner.critic.module.net if isinstance(m, torch.nn.ReLU)]
    assert [(m.in_features, m.out_features) for m in linears] == [
        (OBS_DIM + 3, 64),
        (64, 64),
        (64, 64),
        (64, 1),
    ]
    assert len(relus) == 3


# ---------------------------------------------------------------------------------------------- bad input
def test_update_on_empty_buffer_raises_clear_error():
    learner = make_learner()
    with pytest.raises(ValueError, match="empty replay buffer"):
        learner.update(make_buffer(), 1)
    assert learner.num_updates == 0


@pytest.mark.parametrize("num_steps", [0, -3, 2.0, True])
def test_update_rejects_bad_num_steps(num_steps):
    with pytest.raises(ValueError, match="num_steps"):
        make_learner().update(make_buffer(random_rows(64)), num_steps)


def test_update_names_a_missing_replay_key():
    rows = random_rows(64).exclude(keys.NEXT_TERMINATED)
    with pytest.raises(ValueError, match="terminated"):
        make_learner().update(make_buffer(rows), 1)


def test_update_rejects_done_not_shaped_like_reward():
    rows = random_rows(64)
    rows.set(keys.NEXT_AGENT_REWARD, torch.rand(64, 2))
    with pytest.raises(ValueError, match="must match"):
        make_learner().update(make_buffer(rows), 1)


def test_nan_batch_raises_naming_the_iteration_before_any_optimizer_step():
    good = [random_rows(32, seed=i) for i in range(2)]
    bad = random_rows(32, seed=2)
    bad.get(keys.NEXT_AGENT_REWARD)[5] = float("nan")
    learner, twin = make_learner(seed=1), make_learner(seed=1)
    twin.update(ScriptedBuffer(good), 2)

    with pytest.raises(FloatingPointError, match=r"DDPG update step 2 of 4"):
        learner.update(ScriptedBuffer([*good, bad, random_rows(32, seed=3)]), 4)

    assert learner.num_updates == 2
    assert torch.equal(learner.actor_flat(), twin.actor_flat())
    assert torch.equal(critic_flats(learner)[0], critic_flats(twin)[0])
    assert torch.equal(target_actor_flat(learner), target_actor_flat(twin))


# ---------------------------------------------------------------------------------------------- seeding
def test_same_seed_same_actor_after_k_updates_and_global_rng_untouched():
    rows = random_rows(512)
    state = torch.get_rng_state()
    a = make_learner(seed=7)
    assert torch.equal(torch.get_rng_state(), state)
    b, c = make_learner(seed=7), make_learner(seed=8)
    assert torch.equal(a.actor_flat(), b.actor_flat())
    assert not torch.equal(a.actor_flat(), c.actor_flat())
    for learner in (a, b, c):
        learner.update(make_buffer(rows, seed=3), 5)
    assert torch.equal(a.actor_flat(), b.actor_flat())
    assert torch.equal(critic_flats(a)[0], critic_flats(b)[0])
    assert not torch.equal(a.actor_flat(), c.actor_flat())


# ---------------------------------------------------------------------------------------------- flat vectors
def test_actor_flat_round_trip_resyncs_targets_and_drops_into_a_pool():
    learner, other = make_learner(seed=0), make_learner(seed=1)
    learner.update(make_buffer(random_rows(256)), 5)
    online, target = critic_flats(learner)
    assert not torch.equal(target_actor_flat(learner), learner.actor_flat())  # targets lag after soft updates
    assert not torch.equal(online, target)

    flat = other.actor_flat()
    learner.load_actor_flat(flat)
    assert torch.equal(learner.actor_flat(), flat)
    assert torch.equal(target_actor_flat(learner), flat)
    online, target = critic_flats(learner)
    assert torch.equal(online, target)
    assert len(learner.actor_optimizer.state) == 0
    # The loss shares the actor's parameters: what it trains is what was loaded.
    shared = torch.cat([p.reshape(-1) for p in learner.loss.actor_network_params.values(True, True)])
    assert torch.equal(shared.detach(), flat)

    pool = PolicyPool(ActorConfig(obs_dim=OBS_DIM), 4, generator=torch.Generator().manual_seed(0))
    pid = pool.from_module(learner.actor)
    assert torch.equal(pool.get_flat(pid)[0], module_to_flat(learner.actor))
    obs = torch.rand(5, 4, OBS_DIM)
    expected = learner.actor(TensorDict({keys.OBSERVATION: obs}, batch_size=[5])).get(keys.ACTION)
    got = pool.gather(torch.full((5, 4), pid))(obs)
    torch.testing.assert_close(got, expected)

    learner.update(make_buffer(random_rows(256)), 2)
    assert not torch.equal(learner.actor_flat(), flat)


def test_load_actor_flat_rejects_bad_vectors():
    learner = make_learner()
    with pytest.raises(ValueError, match="shape"):
        learner.load_actor_flat(torch.zeros(10))
    bad = learner.actor_flat().clone()
    bad[0] = float("inf")
    with pytest.raises(ValueError, match="NaN or inf"):
        learner.load_actor_flat(bad)


# ---------------------------------------------------------------------------------------------- checkpoints
def test_state_dict_round_trip_continues_identically():
    rows = random_rows(512)
    a = make_learner(seed=0)
    a.update(make_buffer(rows, seed=1), 4)
    b = make_learner(seed=5)
    b.load_state_dict(a.state_dict())
    assert b.num_updates == 4
    assert torch.equal(b.actor_flat(), a.actor_flat())
    assert torch.equal(target_actor_flat(b), target_actor_flat(a))
    for learner in (a, b):  # Adam moments and targets restored too: the next steps match bit for bit
        learner.update(make_buffer(rows, seed=2), 3)
    assert torch.equal(b.actor_flat(), a.actor_flat())
    assert torch.equal(critic_flats(b)[1], critic_flats(a)[1])


def test_load_state_dict_rejects_another_config():
    state = make_learner().state_dict()
    with pytest.raises(ValueError, match="cfg"):
        make_learner(gamma=0.9).load_state_dict(state)


# ---------------------------------------------------------------------------------------------- issue 11 options
def last_layer(learner: DDPGLearner) -> torch.nn.Linear:
    return [m for m in learner.actor.module.modules() if isinstance(m, torch.nn.Linear)][-1]


def test_frozen_fire_output_stays_the_same_function_and_the_others_train():
    """``frozen_outputs=(2,)`` holds the hidden layers and the fire row bit for bit (weight decay included), so
    the fire output is unchanged on every state; the (dx, dy) rows learn; the forward is the plain actor's."""
    learner = make_learner()
    last = last_layer(learner)
    before_w, before_b = last.weight.detach().clone(), last.bias.detach().clone()
    hidden = learner.actor_flat()[: -last.weight.numel() - last.bias.numel()]
    obs = torch.rand(64, OBS_DIM, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        fire_before = learner.actor.module(obs)[:, 2]
    buffer = make_buffer(random_rows(512))
    learner.update(buffer, 20, frozen_outputs=(2,))
    assert torch.equal(last.weight[2], before_w[2]) and torch.equal(last.bias[2], before_b[2])
    assert torch.equal(learner.actor_flat()[: hidden.numel()], hidden)
    with torch.no_grad():
        assert torch.equal(learner.actor.module(obs)[:, 2], fire_before)
    assert not torch.equal(last.weight[:2], before_w[:2]) and not torch.equal(last.bias[:2], before_b[:2])
    obs = obs[:8]
    plain = PolicyPool(ActorConfig(obs_dim=OBS_DIM), 1)
    plain.add(learner.actor_flat().unsqueeze(0))
    td = learner.actor(TensorDict({keys.OBSERVATION: obs}, batch_size=[8]))
    assert torch.allclose(td[keys.ACTION], plain(obs.unsqueeze(1), torch.zeros(1, dtype=torch.long))[:, 0], atol=1e-6)
    assert not learner.actor.module._forward_hooks  # the gradient mask is removed after the update


def test_frozen_outputs_block_the_actor_gradient():
    """With every output frozen and no weight decay, the actor loss reaches no actor parameter: the actor is
    unchanged bit for bit while the critic learns. With only fire frozen it moves (the (dx, dy) gradient)."""
    learner = make_learner(weight_decay=0.0)
    actor0, critic0 = learner.actor_flat(), critic_flats(learner)[0]
    buffer = make_buffer(random_rows(512))
    learner.update(buffer, 10, frozen_outputs=(0, 1, 2))
    assert torch.equal(learner.actor_flat(), actor0)
    assert not torch.equal(critic_flats(learner)[0], critic0)
    learner.update(buffer, 10, frozen_outputs=(2,))
    assert not torch.equal(learner.actor_flat(), actor0)


def test_frozen_outputs_reject_bad_indices():
    with pytest.raises(ValueError, match="frozen_outputs"):
        make_learner().update(make_buffer(random_rows(64)), 1, frozen_outputs=(3,))


def test_reward_fn_equals_training_on_the_shaped_rewards():
    """``reward_fn`` is exactly training on a buffer holding its rewards (same seeds, same minibatches)."""
    rows = random_rows(256)

    def shaped(batch):
        return batch.get(keys.NEXT_AGENT_REWARD) + 0.5 * batch.get(keys.ACTION)[..., 2:]

    stored = rows.clone()
    stored.set(keys.NEXT_AGENT_REWARD, shaped(rows))
    a, b = make_learner(), make_learner()
    a.update(make_buffer(rows), 15, reward_fn=shaped)
    b.update(make_buffer(stored), 15)
    assert torch.equal(a.actor_flat(), b.actor_flat())
    assert torch.equal(critic_flats(a)[0], critic_flats(b)[0])
    with pytest.raises(ValueError, match="reward_fn must return"):
        make_learner().update(make_buffer(rows), 1, reward_fn=lambda batch: torch.zeros(3))
