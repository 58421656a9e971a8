"""The learners' reward: one definition for every method that trains learners on per-agent experience.

DA-IM's islands and its learners' team, MERL, IM, MRL and the learners' team alone all take the reward of their
learners from here, so that a comparison of methods compares them on one reward::

    r(s_t, a_t) = r_d + fire_bonus * reach(s_t) * clip(a_fire, -1, 1)
                      + range_fire_bonus * in_range_t * clip(a_fire, -1, 1) + transition_bonus * transitions_t

r_d is the env's dense per-agent reward (``("next", "agents", "reward")``, the paper's r_d = 1/d); ``reach(s_t)`` is
1 where an ore the agent's class can act on is in view in the stored state (:func:`~daim_torchrl.diagnostics.
ore_in_reach`); ``in_range_t`` is 1 where, at the step, the agent stood within the interaction radius of an ore
at a stage its class acts on (``("next", "agents", "in_range")``, from the env's state: where its firing counts
towards a transition); ``transitions_t`` counts the ore transitions the agent's class took part in at the step
(``("next", "agents", "transitions")``). With every weight 0 it is the paper's r_d. The terms are ours
(docs/deviations.md): r_d depends on distance only, so it gives the fire output no gradient, and it falls when the
class acts (the acted-on ore stops being its target).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from daim_torchrl import keys
from daim_torchrl.diagnostics import actable_kinds, ore_in_reach
from daim_torchrl.validation import Validated, param


@dataclass(frozen=True)
class RewardConfig(Validated):
    """The terms added to r_d (all 0: the paper's r_d)."""

    fire_bonus: float = param(0.0, ge=0)
    """Weight of the firing term ``reach(s_t) * clip(a_fire, -1, 1)``, paid where an ore is in view; r_d lies in
    [0, 1]."""
    range_fire_bonus: float = param(0.0, ge=0)
    """Weight of the firing term ``in_range_t * clip(a_fire, -1, 1)``, paid only where firing counts (within the
    interaction radius of an ore the class acts on)."""
    transition_bonus: float = param(0.0, ge=0)
    """Added per ore transition the agent's class took part in at the step."""

    @property
    def shaped(self) -> bool:
        """Whether any term is on (the reward is not the stored r_d)."""
        return self.fire_bonus > 0 or self.range_fire_bonus > 0 or self.transition_bonus > 0


def learner_reward(batch: TensorDictBase, class_index: int, config: RewardConfig, actable: torch.Tensor) -> torch.Tensor:
    """The reward of class ``class_index``'s learner on replay rows ``batch`` (N,) (``buffers.TRANSITION_KEYS``).

    Args:
        actable: (3, num_kinds) bool, the ore kinds each class acts on (:func:`~daim_torchrl.diagnostics.
            actable_kinds` of the env's rules).

    Returns:
        (N, 1) rewards, the shape of ``("next", "agents", "reward")``.
    """
    reward = batch.get(keys.NEXT_AGENT_REWARD)
    fire = batch.get(keys.ACTION)[..., 2:].clamp(-1.0, 1.0)  # (N, 1)
    if config.fire_bonus > 0:
        reach = ore_in_reach(batch.get(keys.OBSERVATION), class_index, actable).unsqueeze(-1)  # (N, 1)
        reward = reward + config.fire_bonus * reach.to(fire.dtype) * fire
    if config.range_fire_bonus > 0:
        reward = reward + config.range_fire_bonus * batch.get(keys.NEXT_IN_RANGE) * fire
    if config.transition_bonus > 0:
        reward = reward + config.transition_bonus * batch.get(keys.NEXT_TRANSITIONS)
    return reward


@dataclass(frozen=True)
class LearnerReward:
    """:func:`learner_reward` of one class times ``scale``, as a callable ``batch -> (N, 1)`` that pickles (a learner
    in a Ray actor gets it with its update).

    Examples:
        >>> from daim_torchrl.envs import make_env
        >>> env = make_env("common_interest_mining", num_envs=1)
        >>> reward = LearnerReward.of(0, RewardConfig(transition_bonus=10.0), env.rules)
        >>> reward.config.shaped, reward.class_index
        (True, 0)
    """

    class_index: int
    config: RewardConfig
    actable: torch.Tensor
    scale: float = 1.0

    @classmethod
    def of(cls, class_index: int, config: RewardConfig, rules: torch.Tensor, scale: float = 1.0) -> LearnerReward:
        """The reward of class ``class_index`` under the env's transition ``rules`` (``MiningEnv.rules``)."""
        return cls(class_index, config, actable_kinds(rules), scale)

    def __call__(self, batch: TensorDictBase) -> torch.Tensor:
        return self.scale * learner_reward(batch, self.class_index, self.config, self.actable)


__all__ = ["LearnerReward", "RewardConfig", "learner_reward"]
