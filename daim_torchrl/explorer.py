"""theta^pg's own exploration: noisy episodes of an island's DDPG learner in elite teams, into a replay of its own.

Not in the paper (docs/deviations.md), where R_i holds mainland experience only: trained on the mainland's small
actions alone, the critic extrapolates and the actor saturates at a constant action. Before each island step's
DDPG minibatches (Algorithm 4 line 6), :meth:`Explorer.explore` plays theta^pg in ``rollouts`` elite teams (on its
candidate slots) with N(0, ``noise``^2) action noise, uniform random actions until it has used ``random_frames``
frames, and keeps its class's transitions; :meth:`Explorer.minibatches` then draws each minibatch from R_i and that
replay (``own_share`` of it from the latter, symmetric sampling as in RLPD, Ball et al. 2023).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from daim_torchrl import keys
from daim_torchrl.buffers import (
    TRANSITION_KEYS,
    MixedReplay,
    buffer_state_dict,
    load_buffer_state_dict,
    make_buffer,
)
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.validation import Validated, param


@dataclass
class ExploreConfig(Validated):
    """theta^pg's own episodes (``rollouts`` 0: none, the paper)."""

    rollouts: int = param(0, ge=0)
    """Elite teams theta^pg plays in before each island step's DDPG minibatches; their frames count."""
    noise: float = param(0.3, ge=0)
    """Std of the Gaussian action noise on theta^pg's actions (MERL's learners use 0.4)."""
    buffer_capacity: int = param(20_000, ge=1)
    """Rows of theta^pg's own replay (the mainland adds about 30x more rows per iteration to R_i)."""
    own_share: float = param(0.5, gt=0, le=1)
    """Share of each DDPG minibatch drawn from the own replay, the rest from R_i (0.5: RLPD's symmetric sampling;
    1.0: the own replay only)."""
    random_frames: int = param(0, ge=0)
    """Uniform random actions on theta^pg's slots until the episodes have used this many frames (SpinningUp TD3's
    ``start_steps``): action coverage for the critic before the actor acts."""


class Explorer:
    """theta^pg's exploration for one island, with the replay of its transitions.

    Args:
        config: the settings; batch_size: the DDPG minibatch size (R_i's); seed: the replay's sampling seed.

    Attributes:
        replay: theta^pg's own transitions (``buffers.TRANSITION_KEYS`` rows).
        frames: frames of :meth:`explore` so far (for ``random_frames``).
    """

    def __init__(self, config: ExploreConfig, batch_size: int, device: torch.device | str, seed: int) -> None:
        self.config = config
        self.replay = make_buffer(config.buffer_capacity, batch_size, torch.device(device), seed)
        self.frames = 0

    def explore(self, island, context) -> int:
        """``rollouts`` noisy episodes of ``island``'s theta^pg in the elite teams of ``context`` (an
        ``island.EliteContext``), in the island's env and with its generator; its class's valid transitions go to
        :attr:`replay`. Returns the frames used (also added to ``island.frames``)."""
        n = self.config.rollouts
        teams, pools, _, first, played = island.candidate_teams(n, context.teams, context.pools)
        ids = torch.arange(first, first + n, device=island.device)
        pools[island.class_index].set_flat(ids, island.learner.actor_flat().expand(n, -1))
        result = evaluate_teams(
            island.es_env, pools, teams, workspace=island._workspace,
            action_noise=self.config.noise, noise_slots=played, generator=island.generator,
            random_actions=self.frames < self.config.random_frames,
        )
        frames = int(result[keys.FRAMES].sum())
        island.frames += frames
        self.frames += frames
        trajectories = result[keys.TRAJECTORIES][:, 0]  # (n, S, T)
        rows = trajectories.get(keys.VALID) & played.unsqueeze(-1)
        self.replay.extend(trajectories.select(*TRANSITION_KEYS)[rows])
        return frames

    def minibatches(self, class_replay):
        """What the DDPG minibatches are drawn from: R_i (``class_replay``) and :attr:`replay` mixed, or the own
        replay alone when ``own_share`` is 1."""
        share = self.config.own_share
        if share >= 1.0:
            return self.replay
        return MixedReplay(class_replay, self.replay, batch_size=class_replay.batch_size, shares=(1.0 - share, share))

    def state_dict(self) -> dict:
        return {"frames": self.frames, "replay": buffer_state_dict(self.replay)}

    def load_state_dict(self, state: dict) -> None:
        self.frames = state["frames"]
        load_buffer_state_dict(self.replay, state["replay"], required=TRANSITION_KEYS)


__all__ = ["ExploreConfig", "Explorer"]
