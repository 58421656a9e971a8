"""The paper's actor: a fully connected net with 3 hidden ReLU layers and 3 tanh outputs (paper section 4.4.1).

:func:`make_actor` builds it as a TorchRL-ready :class:`~tensordict.nn.TensorDictModule` that reads
``keys.OBSERVATION`` and writes ``keys.ACTION``. Inside is a plain :class:`torch.nn.Sequential`
``Linear, ReLU, Linear, ReLU, Linear, ReLU, Linear, Tanh``, so its parameter TensorDict
(``TensorDict.from_module(actor)``) has the keys ``("module", "0", "weight")``, ``("module", "0", "bias")``,
``("module", "2", "weight")``, ... in that order. :func:`layer_keys` and :func:`layer_dims` describe that layout
for the vectorized :class:`~daim_torchrl.policies.pool.PolicyPool`, which must compute exactly what this module
computes.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModule

from daim_torchrl import keys
from daim_torchrl.validation import Validated, param

NestedKey = tuple[str, ...]


@dataclass(frozen=True)
class ActorConfig(Validated):
    """Architecture of one actor.

    Attributes:
        obs_dim: observation size: 16 for cooperative mining, 24 for common interest mining (the env's
            ``MiningConfig.obs_dim``).
        action_dim: action size; 3 in the paper, (dx, dy, fire), each squashed to [-1, 1] by tanh.
        hidden_dim: width of every hidden layer. The paper gives 3 hidden ReLU layers but no width: 64 is our
            choice, the size of MERL's nets and the size the population timings in ``TORCHRL-NOTES.md`` were
            measured at.
        num_hidden_layers: number of hidden ReLU layers; 3 in the paper.
    """

    obs_dim: int = param(ge=1)
    action_dim: int = param(3, ge=1)
    hidden_dim: int = param(64, ge=1)
    num_hidden_layers: int = param(3, ge=1)


def layer_dims(cfg: ActorConfig) -> list[tuple[int, int]]:
    """``(in_features, out_features)`` of every Linear layer of the actor, input to output."""
    widths = [cfg.obs_dim] + [cfg.hidden_dim] * cfg.num_hidden_layers + [cfg.action_dim]
    return list(itertools.pairwise(widths))


def layer_keys(cfg: ActorConfig) -> list[tuple[NestedKey, NestedKey]]:
    """``(weight_key, bias_key)`` of every Linear layer in ``TensorDict.from_module(make_actor(cfg))``.

    Linear layers sit at even positions of the Sequential, each followed by its activation.
    """
    return [
        (("module", str(2 * i), "weight"), ("module", str(2 * i), "bias"))
        for i in range(len(layer_dims(cfg)))
    ]


def make_actor(cfg: ActorConfig, *, device: torch.device | str | None = None) -> TensorDictModule:
    """Build the paper's actor, ``keys.OBSERVATION`` (..., obs_dim) -> ``keys.ACTION`` (..., action_dim).

    Weights get PyTorch's default ``nn.Linear`` initialisation from the global RNG; for seeded populations use
    :meth:`PolicyPool.init_random <daim_torchrl.policies.pool.PolicyPool.init_random>`.

    Args:
        cfg: the architecture.
        device: device of the parameters.

    Returns:
        A ``TensorDictModule`` wrapping a plain ``torch.nn.Sequential`` (usable as TorchRL's ``DDPGLoss`` actor).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from daim_torchrl import keys
        >>> actor = make_actor(ActorConfig(obs_dim=24))
        >>> td = actor(TensorDict({keys.OBSERVATION: torch.zeros(8, 12, 24)}, batch_size=[8]))
        >>> td[keys.ACTION].shape
        torch.Size([8, 12, 3])
    """
    layers: list[torch.nn.Module] = []
    dims = layer_dims(cfg)
    for i, (fan_in, fan_out) in enumerate(dims):
        layers.append(torch.nn.Linear(fan_in, fan_out, device=device))
        layers.append(torch.nn.Tanh() if i == len(dims) - 1 else torch.nn.ReLU())
    return TensorDictModule(torch.nn.Sequential(*layers), in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION])
