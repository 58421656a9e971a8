"""Candidate teams: an island's policy played in the mainland's elite teams (Algorithm 4 lines 5 and 7).

A candidate (an ES perturbation, or a product theta^pg / theta^n) of class i plays in an elite team drawn from the
mainland's, in place of one of its class-i slots (:func:`candidate_teams`); the teams are cut to compact
per-call pools (:func:`compact_teams`), and the candidate's own episode is read back from the team's trajectories
(:func:`slot_episodes`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDict

from daim_torchrl.buffers import EpisodeStore
from daim_torchrl.policies import PolicyPool
from daim_torchrl.teams import TeamBatch


def compact_teams(teams: TeamBatch, pools: Sequence[PolicyPool]) -> tuple[TeamBatch, list[PolicyPool]]:
    """``teams`` (n, S) with each class's pool cut to the entries they use, in pool order (``PolicyPool.subset``;
    an empty pool where the class is absent), and the teams' ids remapped into the cut pools."""
    ids = teams.policy_ids.clone()
    local = []
    for c, pool in enumerate(pools):
        mask = teams.classes == c
        used = torch.unique(teams.policy_ids[mask])  # may be empty: the class is absent from these teams
        remap = torch.full((len(pool),), -1, dtype=torch.long, device=ids.device)
        remap[used] = torch.arange(used.numel(), device=ids.device)
        ids[mask] = remap[ids[mask]]  # masked: the pool may be empty
        local.append(pool.subset(used.to(pool.device)))
    return TeamBatch(teams.classes, ids), local


def candidate_teams(
    n: int,
    teams: TeamBatch,
    pools: Sequence[PolicyPool],
    class_index: int,
    *,
    slots: Literal["one", "team_policy"],
    generator: torch.Generator,
    device: torch.device,
) -> tuple[TeamBatch, list[PolicyPool], torch.Tensor, int, torch.Tensor]:
    """``n`` teams drawn from ``teams`` (each with a slot of class ``class_index``), each with one class slot
    replaced by candidate k (k = 0..n-1).

    Returns the teams (indices into compact per-call pools), the pools (class ``class_index`` holds the team-mates
    of that class first, then ``n`` candidate entries, zero until written), the (n,) chosen slot of each team, the
    first candidate entry, and the (n, S) bool slots where the candidate plays (``slots``: "one" the chosen slot;
    "team_policy" every class slot holding the same policy as it,
    :attr:`IslandConfig.candidate_slots <daim_torchrl.island.IslandConfig.candidate_slots>`).
    """
    pick = torch.randint(teams.num_teams, (n,), generator=generator, device=device)
    chosen = teams.to(device)[pick]
    is_cls = (chosen.classes == class_index).float()
    slot = torch.multinomial(is_cls, 1, generator=generator).squeeze(1)  # a uniform class slot of each team
    rows = torch.arange(n, device=device)
    played = torch.zeros_like(chosen.classes, dtype=torch.bool)  # (n, S): the candidate's slots
    if slots == "team_policy":
        played = (chosen.classes == class_index) & (chosen.policy_ids == chosen.policy_ids[rows, slot].unsqueeze(1))
    played[rows, slot] = True
    compact, local_pools = compact_teams(chosen, pools)
    ids = compact.policy_ids
    candidates = local_pools[class_index]
    first = len(candidates)
    candidates.add(torch.zeros(n, candidates.num_params, device=device))
    ids[played] = (first + rows).unsqueeze(1).expand_as(ids)[played]
    return TeamBatch(chosen.classes, ids), local_pools, slot, first, played


def slot_episodes(trajectories: TensorDict, slot: torch.Tensor) -> TensorDict:
    """Episode (n, T) of slot ``slot[k]`` of each team k from trajectories (n, E, S, T) (the first episode)."""
    rows = torch.arange(slot.numel(), device=slot.device)
    picked = trajectories[:, 0][rows, slot]  # (n, T)
    return picked.select(*EpisodeStore.EPISODE_KEYS)


__all__ = ["candidate_teams", "compact_teams", "slot_episodes"]
