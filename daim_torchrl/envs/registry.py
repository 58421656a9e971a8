"""The registry of mining problems by name: ``make_env`` and ``EnvConfig`` (a recipe's choice of problem)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from daim_torchrl.envs.config import PROBLEMS, MiningConfig
from daim_torchrl.envs.mining import MiningEnv
from daim_torchrl.validation import Validated, param

#: Registered problem names -> preset constructors (the one table, ``envs.config.PROBLEMS``).
ENVS = PROBLEMS


def make_env(
    name: str,
    *,
    num_envs: int = 1,
    device: torch.device | str = "cpu",
    seed: int | None = None,
    compile_rules: bool = False,
    **overrides,
) -> MiningEnv:
    """Build a registered mining env.

    Args:
        name: "cooperative_mining" or "common_interest_mining".
        num_envs: teams B (the env's batch size).
        device: torch device.
        seed: seed of the env generator.
        compile_rules: ``torch.compile`` the step's tensor code (see :class:`MiningEnv`).
        **overrides: any :class:`MiningConfig` field (``coupling=6``, ``randomize_layout=True``, ...).

    Raises:
        ValueError: unknown name or unknown / out-of-range override, naming it.

    Examples:
        >>> env = make_env("cooperative_mining", num_envs=4, seed=0, coupling=2)
        >>> env.batch_size, env.team_size
        (torch.Size([4]), 8)
    """
    return MiningEnv(MiningConfig.from_name(name, **overrides), num_envs=num_envs, device=device, seed=seed,
                     compile_rules=compile_rules)


@dataclass
class EnvConfig(Validated):
    """Which mining problem a recipe runs on."""

    name: Literal["common_interest_mining", "cooperative_mining"] = param("common_interest_mining", choices=ENVS)
    """Which mining problem (``daim_torchrl.envs.ENVS``)."""
    coupling: int = param(3, ge=1)
    """c, agents of a class needed at an ore (paper: 3 and 6)."""
    randomize_layout: bool = False
    """New ore map at every reset instead of one shared map."""

    def mining_config(self) -> MiningConfig:
        return MiningConfig.from_name(self.name, coupling=self.coupling, randomize_layout=self.randomize_layout)

    def make(self, num_envs: int, *, device: torch.device | str, seed: int, compile_rules: bool = False) -> MiningEnv:
        return MiningEnv(self.mining_config(), num_envs=num_envs, device=device, seed=seed, compile_rules=compile_rules)
