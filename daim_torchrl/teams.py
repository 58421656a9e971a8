"""Teams: for each agent slot a class id and an index into that class's ``PolicyPool``."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class TeamBatch:
    """A batch of team compositions (paper: a team t is a group of S policies, Algorithm 2 line 6).

    Attributes:
        classes: (num_teams, team_size) int64 class id of every slot.
        policy_ids: (num_teams, team_size) int64 index of every slot's policy in the pool of its class.

    Examples:
        >>> t = TeamBatch(torch.tensor([[0, 1, 2]]), torch.tensor([[4, 0, 1]]))
        >>> t.num_teams, t.team_size
        (1, 3)
        >>> TeamBatch.cat([t, t])[1].policy_ids.tolist()
        [[4, 0, 1]]
    """

    classes: torch.Tensor
    policy_ids: torch.Tensor

    def __post_init__(self) -> None:
        for name in ("classes", "policy_ids"):
            value = getattr(self, name)
            if not isinstance(value, torch.Tensor) or value.dtype != torch.long or value.dim() != 2:
                got = value.dtype if isinstance(value, torch.Tensor) else type(value).__name__
                raise TypeError(f"TeamBatch.{name} must be a 2-D int64 tensor (num_teams, team_size), got {got}")
        if self.classes.shape != self.policy_ids.shape:
            raise ValueError(
                f"TeamBatch.classes {tuple(self.classes.shape)} and policy_ids {tuple(self.policy_ids.shape)} "
                "must have the same shape"
            )

    @property
    def num_teams(self) -> int:
        return self.classes.shape[0]

    @property
    def team_size(self) -> int:
        return self.classes.shape[1]

    @property
    def device(self) -> torch.device:
        return self.classes.device

    def __len__(self) -> int:
        return self.num_teams

    def __getitem__(self, index) -> TeamBatch:
        classes, ids = self.classes[index], self.policy_ids[index]
        if classes.dim() == 1:
            classes, ids = classes.unsqueeze(0), ids.unsqueeze(0)
        return TeamBatch(classes, ids)

    def to(self, device: torch.device | str) -> TeamBatch:
        return TeamBatch(self.classes.to(device), self.policy_ids.to(device))

    def repeat_interleave(self, repeats: int) -> TeamBatch:
        """Each team ``repeats`` times in a row: (num_teams * repeats, team_size)."""
        return TeamBatch(self.classes.repeat_interleave(repeats, 0), self.policy_ids.repeat_interleave(repeats, 0))

    @staticmethod
    def cat(batches: Sequence[TeamBatch]) -> TeamBatch:
        return TeamBatch(torch.cat([b.classes for b in batches]), torch.cat([b.policy_ids for b in batches]))

    @staticmethod
    def fixed(composition: Sequence[int], policy_ids: torch.Tensor) -> TeamBatch:
        """Teams that share one class composition (length team_size) with the given (num_teams, team_size) ids."""
        classes = torch.as_tensor(list(composition), dtype=torch.long, device=policy_ids.device)
        return TeamBatch(classes.expand_as(policy_ids).clone(), policy_ids.long())

    def validate(self, pool_sizes: Sequence[int], *, name: str = "teams") -> None:
        """Raise ``ValueError`` naming ``name`` if a slot refers to a missing class or policy.

        Args:
            pool_sizes: number of policies in the pool of each class, in class order.
        """
        num_classes = len(pool_sizes)
        bad_class = (self.classes < 0) | (self.classes >= num_classes)
        if bool(bad_class.any()):
            raise ValueError(
                f"{name}: class ids {self.classes[bad_class].unique().tolist()} have no pool "
                f"(pools exist for classes 0..{num_classes - 1})"
            )
        sizes = torch.as_tensor(list(pool_sizes), dtype=torch.long, device=self.device)
        limit = sizes[self.classes]
        bad = (self.policy_ids < 0) | (self.policy_ids >= limit)
        if bool(bad.any()):
            team, slot = (int(i) for i in bad.nonzero()[0])
            raise ValueError(
                f"{name}: team {team} slot {slot} refers to policy {int(self.policy_ids[team, slot])} of class "
                f"{int(self.classes[team, slot])}, whose pool holds {int(limit[team, slot])} policies"
            )
