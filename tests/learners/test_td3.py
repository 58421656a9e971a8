"""TD3Learner: the first critic step against a hand-written TD3 target, the delayed actor and targets, its own
noise stream, an exact resume, and a one-step problem it must solve."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from daim_torchrl import keys
from daim_torchrl.learners import TD3Config, TD3Learner
from daim_torchrl.policies import ActorConfig

OBS = 6


def rows(n: int, seed: int = 0, reward=None) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, OBS, generator=g)
    action = torch.rand(n, 3, generator=g) * 2 - 1
    r = torch.rand(n, 1, generator=g) if reward is None else reward(obs, action)
    return TensorDict({
        keys.OBSERVATION: obs, keys.ACTION: action, keys.NEXT_OBSERVATION: torch.randn(n, OBS, generator=g),
        keys.NEXT_AGENT_REWARD: r, keys.NEXT_DONE: torch.zeros(n, 1, dtype=torch.bool),
        keys.NEXT_TERMINATED: torch.rand(n, 1, generator=g) < 0.3}, batch_size=[n])


class FixedBatch:
    """A replay buffer that always samples the same rows."""

    def __init__(self, batch: TensorDict) -> None:
        self.batch = batch

    def __len__(self) -> int:
        return self.batch.shape[0]

    def sample(self) -> TensorDict:
        return self.batch.clone()


def mlp(params: dict, prefix: str, x: torch.Tensor, layers: int, index: int | None = None, tanh: bool = False):
    """A plain ReLU MLP from TD3Loss's parameter TensorDict (``index`` picks one of the stacked critics)."""
    for i in range(layers + 1):
        w, b = params[(*prefix, str(2 * i), "weight")], params[(*prefix, str(2 * i), "bias")]
        if index is not None:
            w, b = w[index], b[index]
        x = x @ w.T + b
        x = torch.relu(x) if i < layers else x
    return torch.tanh(x) if tanh else x


def test_first_critic_step_matches_the_td3_target():
    cfg = TD3Config(gamma=0.9, critic_hidden_dim=16)
    learner = TD3Learner(ActorConfig(obs_dim=OBS, hidden_dim=8, num_hidden_layers=2), cfg, seed=3)
    batch = rows(64)
    loss = learner.loss
    q_params = loss.qvalue_network_params.detach().clone()
    q_target = loss.target_qvalue_network_params.detach().clone()
    a_target = loss.target_actor_network_params.detach().clone()
    gen = torch.Generator()
    gen.set_state(learner._noise_state)
    noise = (torch.randn(64, 3, generator=gen) * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip)
    with torch.no_grad():
        next_obs = batch[keys.NEXT_OBSERVATION]
        next_action = (mlp(a_target, ("module",), next_obs, 2, tanh=True) + noise).clamp(-1, 1)
        sa = torch.cat([next_obs, next_action], -1)
        next_q = torch.minimum(mlp(q_target, ("module", "net"), sa, 2, 0), mlp(q_target, ("module", "net"), sa, 2, 1))
        target = batch[keys.NEXT_AGENT_REWARD] + cfg.gamma * (~batch[keys.NEXT_TERMINATED]).float() * next_q
        s_a = torch.cat([batch[keys.OBSERVATION], batch[keys.ACTION]], -1)
        expected = sum(((mlp(q_params, ("module", "net"), s_a, 2, i) - target) ** 2).mean() for i in range(2))
    stats = learner.update(FixedBatch(batch), 1)
    assert stats["loss_value"] == pytest.approx(float(expected), rel=1e-5)


def test_actor_and_targets_step_every_policy_delay_critic_steps():
    cfg = TD3Config(tau=0.1, actor_lr=1e-2, critic_lr=1e-2, policy_delay=2, critic_hidden_dim=16)
    learner = TD3Learner(ActorConfig(obs_dim=OBS, hidden_dim=8, num_hidden_layers=2), cfg, seed=0)
    buffer = FixedBatch(rows(32))
    actor0 = learner.actor_flat()
    target_q0 = learner.loss.target_qvalue_network_params.detach().clone()
    learner.update(buffer, 1)
    assert torch.equal(learner.actor_flat(), actor0)  # critic only
    assert (learner.loss.target_qvalue_network_params == target_q0).all()
    learner.update(buffer, 1)  # second critic step: the actor and both targets step
    assert not torch.equal(learner.actor_flat(), actor0)
    online = learner.loss.qvalue_network_params.detach()
    expected = target_q0.apply(lambda t, o: (1 - cfg.tau) * t + cfg.tau * o, online)
    got = learner.loss.target_qvalue_network_params.detach()
    for key in expected.keys(True, True):
        torch.testing.assert_close(got[key], expected[key])


def test_noise_stream_is_the_learners_own_and_resumes_exactly():
    actor = ActorConfig(obs_dim=OBS, hidden_dim=8, num_hidden_layers=2)
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a, b = TD3Learner(actor, seed=5), TD3Learner(actor, seed=5)
    assert torch.equal(torch.get_rng_state(), before)  # construction leaves the global RNG alone
    batch = FixedBatch(rows(16, seed=1))
    a.update(batch, 3)
    assert torch.equal(torch.get_rng_state(), before)  # so do the updates (target noise from the learner's stream)
    b.update(batch, 3)
    assert torch.equal(a.actor_flat(), b.actor_flat())
    state = a.state_dict()
    a.update(batch, 4)
    c = TD3Learner(actor, seed=99)
    c.load_state_dict(state)
    c.update(batch, 4)
    assert torch.equal(a.actor_flat(), c.actor_flat())
    with pytest.raises(ValueError, match="cfg"):
        TD3Learner(actor, TD3Config(gamma=0.9), seed=0).load_state_dict(state)


def test_td3_solves_a_one_step_problem():
    """Reward -(a_0 - 0.5)^2 - a_1^2, one step (gamma 0): the actor's a_0 must move from about 0 to 0.5. (A
    critic of width 32 settles at a_0 = 0.39: its piecewise-linear fit of the parabola peaks off 0.5; at 64 the
    actor reaches 0.47-0.50 from 1,000 steps on.)"""
    def reward(obs, action):
        return -((action[:, :1] - 0.5) ** 2) - action[:, 1:2] ** 2

    cfg = TD3Config(gamma=0.0, actor_lr=3e-3, critic_lr=3e-3, tau=0.05, critic_hidden_dim=64)
    learner = TD3Learner(ActorConfig(obs_dim=OBS, hidden_dim=32, num_hidden_layers=2), cfg, seed=0)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(4096), batch_size=128)
    buffer.extend(rows(4096, reward=reward))
    probe = torch.randn(256, OBS, generator=torch.Generator().manual_seed(7))
    start = learner.actor(TensorDict({keys.OBSERVATION: probe}, [256]))[keys.ACTION].detach()
    learner.update(buffer, 1200)
    end = learner.actor(TensorDict({keys.OBSERVATION: probe}, [256]))[keys.ACTION].detach()
    assert abs(float(start[:, 0].mean()) - 0.5) > 0.3  # it had to move
    assert abs(float(end[:, 0].mean()) - 0.5) < 0.1 and float(end[:, 1].abs().mean()) < 0.15


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match=r"^TD3Config\.gamma: must be a finite number in \[0, 1\), got 1\.0$"):
        TD3Config(gamma=1.0)
    with pytest.raises(ValueError, match=r"^TD3Config\.policy_delay: must be an integer >= 1, got 0$"):
        TD3Config(policy_delay=0)
    learner = TD3Learner(ActorConfig(obs_dim=OBS), seed=0)
    with pytest.raises(ValueError, match="num_steps"):
        learner.update(FixedBatch(rows(4)), 0)
    with pytest.raises(ValueError, match="TD3 replay batch lacks"):
        learner.update(FixedBatch(rows(4).exclude(keys.NEXT_TERMINATED)), 1)
