"""What every algorithm built around one mainland shares: its generation count, problem and best team."""

from __future__ import annotations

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

    def best_team(self):
        elites = self.mainland.elites
        return None if elites is None else (self.mainland.pools, elites[0])


__all__ = ["MainlandAlgorithm"]
