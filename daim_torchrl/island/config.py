"""An island's settings (paper section 3.2, Algorithm 4; section 4.4.2 for N)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from daim_torchrl.behavior import BehaviorConfig
from daim_torchrl.es import ESConfig
from daim_torchrl.explorer import ExploreConfig
from daim_torchrl.learner_reward import RewardConfig
from daim_torchrl.learners import DDPGConfig
from daim_torchrl.validation import Validated, param


@dataclass
class IslandConfig(Validated):
    """Hyperparameters of one island."""

    num_updates: int = param(1000, ge=0)
    """N of Algorithm 4: DDPG minibatches per island step (paper 4.4.2: 1000)."""
    es_steps: int | None = param(None, ge=0)
    """ES gradient steps per island step; ``None`` means ``num_updates`` (the paper uses N for both)."""
    novelty_k: int = param(10, ge=1)
    """K of equation 1 (paper: not given; 10 as in NS-ES, Conti et al. 2018)."""
    es: ESConfig = field(default_factory=lambda: ESConfig(rank_normalize=True, antithetic=True))
    """The island's ES. ``ESConfig``'s own defaults are Algorithm 1 as written; the island turns on centred
    ranks and antithetic pairs, since novelty is positive and its scale changes with every refit of the behavior
    space (measured in docs/islands.md)."""
    ddpg: DDPGConfig = field(default_factory=DDPGConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    elite_capacity: int = param(1000, ge=1)
    """Policies kept in the elite archive (lowest Phi evicted; ``archives/elite.py``)."""
    novelty_capacity: int = param(10_000, ge=1)
    """Policies kept in the novelty archive (least recently seen evicted)."""
    product_episodes: int = param(2, ge=1)
    """Elite teams each island product (theta^pg, theta^n) is evaluated in to get its Phi and episode."""
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    """theta^pg's own noisy episodes in elite teams and their replay (:mod:`daim_torchrl.explorer`; ``rollouts`` 0:
    none, the paper)."""
    candidate_slots: Literal["one", "team_policy"] = "one"
    """Where a candidate (ES perturbation, product) plays in its elite team. "one": in place of one uniformly
    chosen class-i slot. "team_policy": in every class-i slot that holds the same policy as that slot (all of
    them in teams that share one policy per class, ``MainlandConfig.mutation_unit="team_policy"``)."""
    fire: Literal["learned", "parent"] = "learned"
    """How theta^pg's class action (the fire output, third action) is trained (ours; docs/deviations.md).

    * "learned": the paper as written: DDPG trains all three outputs of its own actor, one lineage that continues
      across iterations. On r_d alone (which depends on distance only) the fire output gets no useful gradient:
      ``reward.fire_bonus`` gives it one.
    * "parent": each iteration the DDPG actor starts from theta^n's start policy (the elite drawn by Algorithm 4
      line 3; its own weights while A^E is empty) and DDPG trains (dx, dy) only, with the fire output held as
      the parent's exact function of the state: the hidden layers and the last layer's fire row stay the
      parent's and only the last layer's (dx, dy) rows learn (``DDPGLearner.update(frozen_outputs=(2,))``).
      theta^pg's parent uid is then that elite's.
    """
    reward: RewardConfig = field(default_factory=RewardConfig)
    """The DDPG learner's reward (:mod:`daim_torchrl.learner_reward`; both bonuses 0: the paper's r_d)."""

    @property
    def num_es_steps(self) -> int:
        return self.num_updates if self.es_steps is None else self.es_steps


__all__ = ["IslandConfig"]
