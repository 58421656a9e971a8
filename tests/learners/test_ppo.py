"""PPO (IM's islands): GAE and the clipped objective against hand-written references, the behaviour density, a
one-step problem solved, an exact state round trip, and bad episode batches named."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.learners import PPOConfig, PPOLearner
from daim_torchrl.learners.ppo import ADVANTAGE, SAMPLE_LOG_PROB, VALUE_TARGET
from daim_torchrl.policies import ActorConfig

OBS = 6


def episodes(B: int, T: int, seed: int = 0, done_at: int | None = None) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    terminated = torch.zeros(B, T, 1, dtype=torch.bool)
    valid = torch.ones(B, T, dtype=torch.bool)
    done[:, -1] = True  # truncation at the time limit
    if done_at is not None:  # row 0 terminates early; its later steps are padding
        done[0, done_at] = terminated[0, done_at] = True
        valid[0, done_at + 1 :] = False
    return TensorDict({
        keys.OBSERVATION: torch.randn(B, T, OBS, generator=g), keys.ACTION: torch.randn(B, T, 3, generator=g),
        keys.NEXT_OBSERVATION: torch.randn(B, T, OBS, generator=g),
        keys.NEXT_AGENT_REWARD: torch.rand(B, T, 1, generator=g), keys.NEXT_DONE: done,
        keys.NEXT_TERMINATED: terminated, keys.VALID: valid}, batch_size=[B, T])


def test_gae_matches_a_loop_over_time():
    """A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}, delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)."""
    cfg = PPOConfig(gamma=0.9, gae_lambda=0.8)
    learner = PPOLearner(ActorConfig(obs_dim=OBS), cfg, seed=0)
    data = episodes(3, 7, done_at=3)
    with torch.no_grad():
        learner.advantage(data)
        v = learner.critic.module(data.get(keys.OBSERVATION)).squeeze(-1)
        v_next = learner.critic.module(data.get(keys.NEXT_OBSERVATION)).squeeze(-1)
    r = data.get(keys.NEXT_AGENT_REWARD).squeeze(-1)
    done, term = data.get(keys.NEXT_DONE).squeeze(-1).float(), data.get(keys.NEXT_TERMINATED).squeeze(-1).float()
    expected = torch.zeros_like(r)
    for b in range(3):
        running = 0.0
        for t in reversed(range(7)):
            delta = r[b, t] + cfg.gamma * (1 - term[b, t]) * v_next[b, t] - v[b, t]
            running = delta + cfg.gamma * cfg.gae_lambda * (1 - done[b, t]) * running
            expected[b, t] = running
    valid = data.get(keys.VALID)
    got = data.get(ADVANTAGE).squeeze(-1)
    torch.testing.assert_close(got[valid], expected[valid], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(data.get(VALUE_TARGET).squeeze(-1)[valid], (expected + v)[valid], rtol=1e-5, atol=1e-5)


def test_log_prob_and_clipped_objective_match_the_formulas():
    cfg = PPOConfig(action_std=0.5, clip_epsilon=0.2)
    learner = PPOLearner(ActorConfig(obs_dim=OBS), cfg, seed=1)
    data = episodes(2, 5).reshape(-1)
    with torch.no_grad():
        mean = learner.actor.module(data.get(keys.OBSERVATION))
    normal = torch.distributions.Normal(mean, 0.5)
    action = data.get(keys.ACTION)
    torch.testing.assert_close(learner.log_prob(data), normal.log_prob(action).sum(-1))
    old = normal.log_prob(action).sum(-1) + torch.linspace(-0.5, 0.5, 10)  # ratios on both sides of the clip
    advantage = torch.linspace(-1.0, 1.0, 10).unsqueeze(-1)
    data.set(SAMPLE_LOG_PROB, old)
    data.set(ADVANTAGE, advantage)
    data.set(VALUE_TARGET, torch.zeros(10, 1))
    out = learner.loss(data)
    ratio = (normal.log_prob(action).sum(-1) - old).exp().unsqueeze(-1)
    surrogate = torch.minimum(ratio * advantage, ratio.clamp(0.8, 1.2) * advantage)
    torch.testing.assert_close(out["loss_objective"], -surrogate.mean(), rtol=1e-5, atol=1e-6)


def bandit(learner: PPOLearner, target: torch.Tensor, n: int, g: torch.Generator) -> TensorDict:
    """One-step episodes: reward -|a - target|^2 / 3 for actions drawn from the learner's policy."""
    obs = torch.randn(n, 1, OBS, generator=g)
    with torch.no_grad():
        mean = learner.actor.module(obs)
    action = mean + learner.cfg.action_std * torch.randn(mean.shape, generator=g)
    reward = -((action.clamp(-1, 1) - target) ** 2).mean(-1, keepdim=True)
    ones = torch.ones(n, 1, 1, dtype=torch.bool)
    return TensorDict({keys.OBSERVATION: obs, keys.ACTION: action, keys.NEXT_OBSERVATION: obs,
                       keys.NEXT_AGENT_REWARD: reward, keys.NEXT_DONE: ones, keys.NEXT_TERMINATED: ones,
                       keys.VALID: ones.squeeze(-1)}, batch_size=[n, 1])


def test_ppo_solves_a_one_step_problem():
    """The actor's output moves to a fixed target action: its squared error falls below a tenth of the start's."""
    learner = PPOLearner(ActorConfig(obs_dim=OBS), PPOConfig(lr=3e-3, minibatch_size=128), seed=0)
    target = torch.tensor([0.5, -0.5, 0.25])
    g = torch.Generator().manual_seed(0)
    probe = torch.randn(256, OBS, generator=g)

    def error() -> float:
        with torch.no_grad():
            return float(((learner.actor.module(probe) - target) ** 2).mean())

    start = error()
    for _ in range(25):
        learner.update(bandit(learner, target, 512, g))
    assert error() < 0.1 * start, (start, error())


def test_state_dict_round_trip_continues_identically():
    a = PPOLearner(ActorConfig(obs_dim=OBS), PPOConfig(minibatch_size=16), seed=3)
    a.update(episodes(2, 10, seed=1))
    b = PPOLearner(ActorConfig(obs_dim=OBS), PPOConfig(minibatch_size=16), seed=4)
    b.load_state_dict(a.state_dict())
    data = episodes(2, 10, seed=2)
    assert a.update(data.clone()) == b.update(data.clone())
    assert torch.equal(a.actor_flat(), b.actor_flat()) and a.num_updates == b.num_updates


def test_reward_fn_replaces_the_reward_and_bad_batches_are_named():
    learner = PPOLearner(ActorConfig(obs_dim=OBS), PPOConfig(minibatch_size=16), seed=0)
    data = episodes(2, 4)
    seen = []
    learner.update(data, reward_fn=lambda ep: seen.append(ep) or torch.zeros(2, 4, 1))
    assert seen and seen[0] is data
    with pytest.raises(ValueError, match="reward_fn"):
        learner.update(data, reward_fn=lambda ep: torch.zeros(8, 1))
    with pytest.raises(ValueError, match=r"\('next', 'done'\)"):
        learner.update(data.exclude(keys.NEXT_DONE))
    with pytest.raises(ValueError, match="batch \\(B, T\\)"):
        learner.update(data.reshape(-1))
    with pytest.raises(ValueError, match=r"^PPOConfig\.minibatch_size: must be an integer >= 1, got 0$"):
        PPOConfig(minibatch_size=0)
