"""The islands' diversity search (Algorithm 4 lines 4-5; Algorithm 1): an OpenAI-ES on novelty psi (equation 1),
as ask/tell (:class:`DiversitySearch`), and a scheduler that runs several islands' searches in one env call per ES
step (:class:`SearchScheduler`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.envs import MiningEnv
from daim_torchrl.es import OpenAIES
from daim_torchrl.island.candidates import slot_episodes
from daim_torchrl.island.state import IslandError
from daim_torchrl.policies import PolicyPool
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch


@dataclass
class DiversitySearch:
    """One island step's OpenAI-ES on novelty (Algorithm 4 lines 4-5) as ask/tell, as pyribs' emitters.

    :meth:`ask` writes the Z perturbations of this ES step into their candidate entries of :attr:`pools` and
    returns them (Z, P); the caller rolls :attr:`teams` out with :attr:`pools` (one env row per team, the
    candidate k playing in team k) and hands the result to :meth:`tell`, which scores each candidate's episode by
    equation 1 against the island's novelty archive and steps the ES. After ``steps`` tells :attr:`done` is True and
    :meth:`result` gives theta^n. The island's frames count every told row.
    """

    island: Any
    """The :class:`~daim_torchrl.island.Island` whose class the candidates are, whose novelty archive scores them
    and whose frames count them."""
    es: OpenAIES
    teams: TeamBatch
    """(Z, S) the candidates' teams (indices into :attr:`pools`)."""
    pools: list
    """Per class, the teams' policies: class i holds the team-mates of that class, then the Z candidates."""
    slot: torch.Tensor
    """(Z,) the slot whose episode scores each candidate."""
    ids: torch.Tensor
    """(Z,) the candidates' entries in ``pools[i]``."""
    steps: int
    step: int = 0
    novelty_sum: float = 0.0

    @property
    def done(self) -> bool:
        return self.step >= self.steps

    def ask(self) -> torch.Tensor:
        """(Z, P) this ES step's perturbed policies, also written into their entries of :attr:`pools`."""
        island = self.island
        candidates = self.es.ask()
        if not bool(torch.isfinite(candidates).all()):
            raise IslandError(f"island {island.class_index}, iteration {island.iterations}: ES step {self.step} is non-finite")
        self.pools[island.class_index].set_flat(self.ids, candidates)
        return candidates

    def tell(self, result: TensorDict) -> None:
        """Score the episodes of the asked candidates (``evaluate_teams`` of :attr:`teams`, (Z,) rows) and step."""
        island = self.island
        island.frames += int(result[keys.FRAMES].sum())
        descriptors = island.behavior.encode(slot_episodes(result[keys.TRAJECTORIES], self.slot))
        psi = island.novelty.novelty(descriptors, island.config.novelty_k)  # equation 1
        self.es.tell(psi)
        self.novelty_sum += float(psi.mean())
        self.step += 1

    def run(self, env: MiningEnv, *, workspace: dict | None = None) -> None:
        """Ask and tell to the end, every step's candidates rolled out in ``env`` (``Z`` rows: the island's own)."""
        while not self.done:
            self.ask()
            self.tell(evaluate_teams(env, self.pools, self.teams, workspace=workspace))

    def result(self) -> tuple[torch.Tensor, dict[str, float]]:
        """theta^n (P,) and ``{"es_novelty": mean psi over the steps}``."""
        return self.es.theta, {"es_novelty": self.novelty_sum / max(1, self.steps)}


class SearchScheduler:
    """Several islands' searches asked and told together, every ES step's candidates of all of them in one
    ``evaluate_teams`` call (Algorithm 2 runs the islands "in parallel"; a scheduler over emitters, as pyribs').

    The searches' teams are stacked (search k's Z teams after the earlier ones'), and per class their pools are
    concatenated once, each team's policy ids shifted by the entries before its search's; :meth:`ask` writes
    every search's asked candidates into their merged entries, the caller rolls :attr:`teams` out with
    :attr:`pools`, and :meth:`tell` tells each search its own rows. The result of search k equals
    :meth:`Island.diversity_search <daim_torchrl.island.Island.diversity_search>` on an env whose episodes are those
    rows (the spawns come from the caller's env, not the island's own: the random stream of the candidates'
    episodes differs from the sequential path).

    Args:
        searches: from :meth:`Island.start_search <daim_torchrl.island.Island.start_search>`, with equal ``steps``.
    """

    def __init__(self, searches: Sequence[DiversitySearch]) -> None:
        if not searches:
            raise ValueError("SearchScheduler: searches is empty")
        if len({search.steps for search in searches}) != 1:
            raise ValueError(f"SearchScheduler: the searches must take equal steps, got {[s.steps for s in searches]}")
        self.searches = list(searches)
        num_classes = len(searches[0].pools)
        merged, ids, offsets = [], [], [[0] * num_classes for _ in searches]
        for c in range(num_classes):
            flats = []
            for k, search in enumerate(searches):
                offsets[k][c] = sum(f.shape[0] for f in flats)
                pool = search.pools[c]
                flats.append(pool.get_flat(torch.arange(len(pool), device=pool.device)))
            pool = searches[0].pools[c].empty(max(1, sum(f.shape[0] for f in flats)))
            total = torch.cat(flats)
            if total.shape[0]:
                pool.add(total)
            merged.append(pool)
        shifted = []
        for k, search in enumerate(searches):
            teams = search.teams
            shift = torch.tensor(offsets[k], dtype=torch.long, device=teams.classes.device)[teams.classes]
            shifted.append(TeamBatch(teams.classes, teams.policy_ids + shift))
            ids.append(search.ids + offsets[k][search.island.class_index])
        #: Per class, the merged pool of every search's team-mates and candidates.
        self.pools: list[PolicyPool] = merged
        #: (sum Z, S) every search's teams, indices into :attr:`pools`.
        self.teams = TeamBatch.cat(shifted)
        self._ids = ids
        self._rows = torch.tensor([0] + [s.teams.num_teams for s in searches]).cumsum(0).tolist()

    @property
    def done(self) -> bool:
        return self.searches[0].done

    def ask(self) -> None:
        """Every search's next candidates, written into their entries of :attr:`pools`."""
        for search, merged_ids in zip(self.searches, self._ids, strict=True):
            self.pools[search.island.class_index].set_flat(merged_ids, search.ask())

    def tell(self, result: TensorDict) -> None:
        """``evaluate_teams`` of :attr:`teams` ((sum Z,) rows): each search told its own rows."""
        for k, search in enumerate(self.searches):
            search.tell(result[self._rows[k] : self._rows[k + 1]])

    def run(self, env: MiningEnv, *, workspace: dict | None = None) -> None:
        """Ask and tell to the end, each step's candidates rolled out in ``env`` (``num_envs`` = the total of the
        searches' Z fits them in one chunk)."""
        while not self.done:
            self.ask()
            self.tell(evaluate_teams(env, self.pools, self.teams, workspace=workspace))


def run_searches(searches: Sequence[DiversitySearch], env: MiningEnv, *, workspace: dict | None = None) -> None:
    """Run several islands' searches to their end in ``env`` (a :class:`MiningEnv` of the problem, on the islands'
    map), all of them together (:class:`SearchScheduler`); nothing when ``searches`` is empty."""
    if searches:
        SearchScheduler(searches).run(env, workspace=workspace)


__all__ = ["DiversitySearch", "SearchScheduler", "run_searches"]
