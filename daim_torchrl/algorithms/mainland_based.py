"""What every algorithm built around one mainland shares: its generation count, problem and best team."""

from __future__ import annotations

from daim_torchrl import keys
from daim_torchrl.algorithms.base import Algorithm


class MainlandAlgorithm(Algorithm):
    """An :class:`Algorithm` with a :class:`~daim_torchrl.mainland.Mainland` (``self.mainland``) evaluated on one
    batched mining env (``self.env``): CCEA, DA-IM and the baselines built on a mainland."""

    @property
    def generation(self) -> int:
        return self.mainland.generation

    @property
    def env_config(self):
        return self.env.config

    def generation_metrics(self, result, told) -> dict[str, float]:
        """The ``mainland/...`` metrics of one generation: its ``evaluate_teams`` ``result`` and the told
        :class:`~daim_torchrl.mainland.Generation` (after ``best_phi`` has taken it in)."""
        return {
            "mainland/best_transitions": float(result[keys.CLASS_FITNESS].sum(-1).max()),
            "mainland/best_phi": told.best_phi,
            "mainland/best_phi_so_far": self.best_phi,
            "mainland/mean_phi": told.mean_phi,
            "mainland/mutated": float(told.mutated),
            "mainland/generation": float(self.mainland.generation),
        }

    def best_team(self):
        elites = self.mainland.elites
        return None if elites is None else (self.mainland.pools, elites[0])

    def elite_teams(self):
        """The mainland's elite teams of the last generation (best first) and its pools."""
        elites = self.mainland.elites
        return None if elites is None else (self.mainland.pools, elites)


__all__ = ["MainlandAlgorithm"]
