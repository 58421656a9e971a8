"""The island of one agent class (paper section 3.2, Figure 2, Algorithm 4).

An island holds, for one class i: the class's replay buffer R_i (shared with the mainland's rollouts), a DDPG
learner, a behavior space (trajectory autoencoder), an elite archive A^E, a novelty archive A^N and an
OpenAI-ES. :meth:`Island.step` runs Algorithm 4:

1. ``update_projection``: refit the behavior space on the class's episodes, re-encode both archives (line 2);
2. draw a start policy theta^n from the elite archive with probability proportional to Phi (line 3);
3. N ES steps on novelty psi (equation 1): every perturbation is rolled out in place of a class-i slot of an
   elite team, all Z perturbations in one batched env call, its episode encoded and scored against A^N (line 5);
4. N DDPG minibatches from R_i on the dense reward (line 6);
5. theta^pg and theta^n are evaluated in elite teams and added to both archives (line 7).

How theta^pg's fire output is trained is :attr:`IslandConfig.fire`, its reward :attr:`IslandConfig.reward`
(:mod:`daim_torchrl.learner_reward`): r_d depends on distance only, so DDPG on r_d alone gives the fire output no
useful gradient (``docs/islands.md``).

The package holds one idea per module: :mod:`~daim_torchrl.island.config` (:class:`IslandConfig`),
:mod:`~daim_torchrl.island.island` (:class:`Island`, Algorithm 4), :mod:`~daim_torchrl.island.candidates` (the
candidates' elite teams), :mod:`~daim_torchrl.island.search` (the diversity search and its scheduler) and
:mod:`~daim_torchrl.island.state` (the elite context and the island's error).

The ES rollouts are the only environment use of an island; they go through
:func:`daim_torchrl.rollout.evaluate_teams`, and their frames are counted in ``Island.frames``.
"""

from daim_torchrl.island.candidates import candidate_teams, compact_teams, slot_episodes
from daim_torchrl.island.config import IslandConfig
from daim_torchrl.island.island import Island, IslandStep
from daim_torchrl.island.search import DiversitySearch, SearchScheduler, run_searches
from daim_torchrl.island.state import PRODUCT_FIELDS, EliteContext, IslandError

__all__ = ["PRODUCT_FIELDS", "DiversitySearch", "EliteContext", "Island", "IslandConfig", "IslandError", "IslandStep",
           "SearchScheduler", "candidate_teams", "compact_teams", "run_searches", "slot_episodes"]
