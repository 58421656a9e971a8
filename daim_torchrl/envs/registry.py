"""``make_env``: the registry of mining problems by name."""

from __future__ import annotations

import torch

from daim_torchrl.envs.config import MiningConfig
from daim_torchrl.envs.mining import MiningEnv

#: Registered problem names -> preset constructors.
ENVS = {
    "cooperative_mining": MiningConfig.cooperative,
    "common_interest_mining": MiningConfig.common_interest,
}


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
    if name not in ENVS:
        raise ValueError(f"unknown env {name!r}; registered: {sorted(ENVS)}")
    return MiningEnv(ENVS[name](**overrides), num_envs=num_envs, device=device, seed=seed, compile_rules=compile_rules)
