"""The learner stacks (:mod:`daim_torchrl.learners.stack`): a batched update of L learners equals each learner's own
``update()`` (TorchRL's ``DDPGLoss``, ``TD3Loss``, ``ClipPPOLoss``) on the same minibatches and seeds.

Tolerances. The stack computes the same formulas in another summation order (``baddbmm`` over the learners
instead of one ``addmm`` per learner), so the two differ by float rounding, which Adam amplifies: its step
``lr * m / (sqrt(v) + eps)`` turns a rounding error dg of a gradient component into a parameter error of up to
``lr * dg / eps``. In float64, dg ~ 1e-15 for gradients of order 1, so S steps at lr 1e-3 (the fastest rate
below) differ by at most about ``S * 1e-3 * 1e-15 / 1e-8 = S * 1e-10``, 4e-9 for the 40 steps of these tests
(measured: up to 1.2e-9 for DDPG, 3e-15 for TD3); Adam's moments follow those parameter differences through the
loss (measured: up to 1e-8 of each moment tensor's largest entry). The float64 checks use 1e-7, five orders of magnitude below the 0.02-0.05 that the
updates move the parameters (checked too). In float32 (the runs' dtype) the same steps measured up to 2.3e-7; the
float32 checks use 1e-4, a check that the default dtype runs the same maths, not a precision bound.
"""

from __future__ import annotations

import pytest
import torch
from stack_helpers import (
    FixedReplay,
    default_dtype,
    episodes,
    max_difference,
    optimizer_difference,
    replay_rows,
)

from daim_torchrl import keys
from daim_torchrl.learners import (
    DDPGConfig,
    DDPGLearner,
    DDPGStack,
    LearnerGroup,
    PPOConfig,
    PPOLearner,
    PPOStack,
    TD3Config,
    TD3Learner,
    TD3Stack,
)
from daim_torchrl.learners.stack import StackedAdam
from daim_torchrl.policies import ActorConfig

OBS = 16
STEPS, BATCH = 20, 32
TOLERANCE = {torch.float64: 1e-7, torch.float32: 1e-4}
#: Faster rates than the defaults, so that 20 steps move every parameter well past rounding.
OFF_POLICY = {"ddpg": (DDPGLearner, DDPGStack, DDPGConfig(actor_lr=1e-3, tau=0.05, weight_decay=1e-3)),
              "ddpg_clipped": (DDPGLearner, DDPGStack, DDPGConfig(actor_lr=1e-3, grad_clip_norm=0.1)),
              "td3": (TD3Learner, TD3Stack, TD3Config(actor_lr=1e-3, critic_lr=1e-3, tau=0.05))}


def doubled_reward(batch):
    return 2.0 * batch.get(keys.NEXT_AGENT_REWARD) + 0.5


def off_policy_pair(kind: str, dtype, n: int = 3, phases=(0, 1, 0)):
    """Two identical sets of n learners (seeds 0..n-1); TD3's learner 1 starts in the other policy-delay phase."""
    Learner, _, cfg = OFF_POLICY[kind]
    with default_dtype(dtype):
        sets = [[Learner(ActorConfig(obs_dim=OBS), cfg, seed=s) for s in range(n)] for _ in range(2)]
    for learners in sets:
        for learner, phase in zip(learners, phases, strict=False):
            learner.num_updates = phase
    return sets


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("kind", sorted(OFF_POLICY))
def test_the_off_policy_stack_equals_each_learners_own_update(kind, dtype):
    _, Stack, _ = OFF_POLICY[kind]
    stacked, alone = off_policy_pair(kind, dtype)
    generator = torch.Generator().manual_seed(1)
    rows = [replay_rows(2 * STEPS * BATCH, OBS, generator, dtype) for _ in stacked]
    reward_fns = [None, doubled_reward, None]
    buffers = [FixedReplay(r, BATCH) for r in rows]
    own = [FixedReplay(r, BATCH) for r in rows]
    for _ in range(2):  # twice: the second call starts from the moments and targets the first wrote back
        got = Stack(stacked).update(buffers, STEPS, reward_fns=reward_fns)
        want = [learner.update(buffer, STEPS, reward_fn=fn) for learner, buffer, fn in zip(alone, own, reward_fns,
                                                                                            strict=True)]
    for a, b, g, w in zip(stacked, alone, got, want, strict=True):
        assert a.num_updates == b.num_updates
        assert max_difference(a, b) < TOLERANCE[dtype]
        assert optimizer_difference(a, b) < TOLERANCE[dtype]
        assert g["num_steps"] == w["num_steps"] == STEPS
        for key in ("loss_actor", "loss_value"):
            assert g[key] == pytest.approx(w[key], rel=1e-6, abs=1e-9)
        if kind == "td3":
            assert torch.equal(a._noise_state, b._noise_state)
        assert max_difference(a, b) < TOLERANCE[dtype]
    # the update moved every learner (the comparison is not between two untouched copies)
    fresh = off_policy_pair(kind, dtype)[0]
    assert all(max_difference(a, f) > 1e-2 for a, f in zip(stacked, fresh, strict=True))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_ppo_stack_equals_each_learners_own_update(dtype):
    cfg = PPOConfig(minibatch_size=16, lr=1e-3)
    with default_dtype(dtype):
        stacked, alone = ([PPOLearner(ActorConfig(obs_dim=OBS), cfg, seed=s) for s in range(4)] for _ in range(2))
    generator = torch.Generator().manual_seed(2)
    data = [episodes(B, 10, OBS, generator, dtype) for B in (3, 7, 1, 5)]  # ragged: 1 to 4 minibatches per epoch
    reward_fns = [None, lambda e: 3.0 * e.get(keys.NEXT_AGENT_REWARD), None, None]
    for _ in range(2):
        got = PPOStack(stacked).update(data, reward_fns)
        want = [learner.update(d, reward_fn=fn) for learner, d, fn in zip(alone, data, reward_fns, strict=True)]
    for a, b, g, w in zip(stacked, alone, got, want, strict=True):
        assert a.num_updates == b.num_updates and g["num_steps"] == w["num_steps"]
        assert g["transitions"] == w["transitions"]
        assert max_difference(a, b) < TOLERANCE[dtype]
        # PPO's moments: 10x the tolerance (measured up to 2e-7 in float64: the clipped surrogate's kinks, where a
        # ratio at the clip bound or a tie in the min switches the gradient, sit in every minibatch)
        assert optimizer_difference(a, b) < 10 * TOLERANCE[dtype]
        assert torch.equal(a.generator.get_state(), b.generator.get_state())
        for key in ("loss_objective", "loss_critic"):
            assert g[key] == pytest.approx(w[key], rel=1e-5, abs=1e-8)
    assert len({learner.num_updates for learner in stacked}) > 1  # the learners took different numbers of steps


@pytest.mark.parametrize("kind", ["ddpg", "td3", "ppo"])
def test_one_learners_data_never_moves_another_learner(kind):
    """Learner 1 gets other data (rewards x 100) in the second run; learners 0 and 2 end bit for bit as before,
    moments and counts included."""
    ends = []
    for scale in (1.0, 100.0):
        generator = torch.Generator().manual_seed(3)
        if kind == "ppo":
            learners = [PPOLearner(ActorConfig(obs_dim=OBS), PPOConfig(minibatch_size=16), seed=s) for s in range(3)]
            data = [episodes(B, 10, OBS, generator) for B in (3, 5, 2)]
            fns = [None, lambda e, s=scale: s * e.get(keys.NEXT_AGENT_REWARD), None]
            PPOStack(learners).update(data, fns)
        else:
            learners = off_policy_pair(kind, torch.float32)[0]
            rows = [replay_rows(STEPS * BATCH, OBS, generator) for _ in learners]
            fns = [None, lambda b, s=scale: s * b.get(keys.NEXT_AGENT_REWARD), None]
            OFF_POLICY[kind][1](learners).update([FixedReplay(r, BATCH) for r in rows], STEPS, reward_fns=fns)
        ends.append(learners)
    (a0, a1, a2), (b0, b1, b2) = ends
    assert max_difference(a0, b0) == 0 and max_difference(a2, b2) == 0
    assert optimizer_difference(a0, b0) == 0 and optimizer_difference(a2, b2) == 0
    assert max_difference(a1, b1) > 1e-4  # learner 1 did see its other data


@pytest.mark.parametrize("kind", ["ddpg", "td3"])
def test_a_stack_resumes_exactly_from_its_learners_checkpoints(kind):
    Learner, Stack, cfg = OFF_POLICY[kind]
    generator = torch.Generator().manual_seed(4)
    rows = [replay_rows(2 * STEPS * BATCH, OBS, generator) for _ in range(3)]
    whole = off_policy_pair(kind, torch.float32)[0]
    buffers = [FixedReplay(r, BATCH) for r in rows]
    Stack(whole).update(buffers, STEPS)
    Stack(whole).update(buffers, STEPS)
    first = off_policy_pair(kind, torch.float32)[0]
    resumed_buffers = [FixedReplay(r, BATCH) for r in rows]
    Stack(first).update(resumed_buffers, STEPS)
    states = [learner.state_dict() for learner in first]
    resumed = [Learner(ActorConfig(obs_dim=OBS), cfg, seed=100 + s) for s in range(3)]  # other initial weights
    for learner, state in zip(resumed, states, strict=True):
        learner.load_state_dict(state)
    Stack(resumed).update(resumed_buffers, STEPS)
    for a, b in zip(whole, resumed, strict=True):
        assert max_difference(a, b) == 0 and optimizer_difference(a, b) == 0 and a.num_updates == b.num_updates


def test_stacked_adam_with_masks_equals_torch_adam_per_row():
    """Rows step only where active; each row follows torch.optim.Adam on its own tensor, with its own step count."""
    generator = torch.Generator().manual_seed(5)
    L, P = 3, 7
    start = torch.randn(L, P, generator=generator, dtype=torch.float64)
    grads = torch.randn(6, L, P, generator=generator, dtype=torch.float64)
    active = torch.tensor([[1, 1, 1], [1, 0, 1], [0, 0, 1], [1, 1, 0], [1, 0, 0], [1, 1, 1]], dtype=torch.bool)
    param = start.clone()
    adam = StackedAdam(lr=1e-2, betas=(0.9, 0.999), eps=1e-8, weight_decay=1e-3, exp_avg=torch.zeros_like(param),
                       exp_avg_sq=torch.zeros_like(param), steps=torch.zeros(L, dtype=torch.float64))
    for g, a in zip(grads, active, strict=True):
        adam.step(param, g, active=a)
    for row in range(L):
        p = torch.nn.Parameter(start[row].clone())
        reference = torch.optim.Adam([p], lr=1e-2, weight_decay=1e-3)
        for g, a in zip(grads, active, strict=True):
            if a[row]:
                p.grad = g[row].clone()
                reference.step()
        assert torch.allclose(param[row], p.detach(), rtol=0, atol=1e-14)
        assert float(adam.steps[row]) == float(active[:, row].sum()) == reference.state[p]["step"]


def test_bad_learners_and_data_are_named():
    small = DDPGLearner(ActorConfig(obs_dim=OBS), seed=0)
    with pytest.raises(ValueError, match="learner 1 has actor_cfg"):
        DDPGStack([small, DDPGLearner(ActorConfig(obs_dim=OBS + 2), seed=1)])
    with pytest.raises(ValueError, match="learner 1 has cfg"):
        DDPGStack([small, DDPGLearner(ActorConfig(obs_dim=OBS), DDPGConfig(tau=0.1), seed=1)])
    with pytest.raises(TypeError, match="learner 1 is a TD3Learner"):
        DDPGStack([small, TD3Learner(ActorConfig(obs_dim=OBS), seed=1)])
    generator = torch.Generator().manual_seed(6)
    stack = DDPGStack([small, DDPGLearner(ActorConfig(obs_dim=OBS), seed=1)])
    ok = FixedReplay(replay_rows(STEPS * BATCH, OBS, generator), BATCH)
    other_class = FixedReplay(replay_rows(STEPS * BATCH, OBS + 8, generator), BATCH)  # another class's rows
    with pytest.raises(ValueError, match="observation"):
        stack.update([ok, other_class], 2)
    with pytest.raises(ValueError, match=r"learner 1.*shape \(64, 1\), got \(64,\)"):
        stack.update([ok, FixedReplay(ok.rows, BATCH)], 2, reward_fns=[None, lambda b: b.get(keys.NEXT_AGENT_REWARD)[:, 0]])
    with pytest.raises(ValueError, match="learner 1's replay buffer is empty"):
        stack.update([ok, FixedReplay(ok.rows[:0], BATCH)], 2)
    with pytest.raises(ValueError, match="got 1 buffers"):
        stack.update([ok], 2)
    bad = FixedReplay(ok.rows.clone(), BATCH)
    bad.rows.get(keys.NEXT_AGENT_REWARD)[:] = float("nan")
    with pytest.raises(FloatingPointError, match=r"learner\(s\) \[1\]"):
        stack.update([FixedReplay(ok.rows, BATCH), bad], 2)
    ppo = [PPOLearner(ActorConfig(obs_dim=OBS), seed=0), PPOLearner(ActorConfig(obs_dim=OBS), seed=1)]
    data = episodes(3, 10, OBS, generator)
    no_valid = data.clone()
    no_valid.get(keys.VALID)[:] = False
    with pytest.raises(ValueError, match=r"learner\(s\) \[1\] have no valid step"):
        PPOStack(ppo).update([data, no_valid])
    with pytest.raises(ValueError, match="PPO stack learner 1: episodes lack"):
        PPOStack(ppo).update([data, data.exclude(keys.VALID)])


def test_a_group_that_cannot_batch_falls_back_to_the_loop_and_says_so_once():
    said = []
    group = LearnerGroup(notify=said.append)
    mixed = [DDPGLearner(ActorConfig(obs_dim=OBS), seed=0), DDPGLearner(ActorConfig(obs_dim=OBS, hidden_dim=32), seed=1)]
    generator = torch.Generator().manual_seed(7)
    reference = [DDPGLearner(ActorConfig(obs_dim=OBS), seed=0), DDPGLearner(ActorConfig(obs_dim=OBS, hidden_dim=32),
                                                                            seed=1)]
    rows = [replay_rows(4 * STEPS * BATCH, OBS, generator) for _ in mixed]
    buffers, own = [FixedReplay(r, BATCH) for r in rows], [FixedReplay(r, BATCH) for r in rows]
    for _ in range(2):
        group.update(mixed, buffers, STEPS)
        for learner, buffer in zip(reference, own, strict=True):
            learner.update(buffer, STEPS)
    assert len(said) == 1 and "learner 1 has actor_cfg" in said[0] and "one after another" in said[0]
    assert all(max_difference(a, b) == 0 for a, b in zip(mixed, reference, strict=True))  # the learners' own update
    same = [DDPGLearner(ActorConfig(obs_dim=OBS), seed=s) for s in range(2)]
    assert LearnerGroup.why_not(same) is None
    assert group.update([], [], STEPS) == []
