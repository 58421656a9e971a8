"""The methods a comparison runs: :data:`METHODS`, name -> :class:`Method` (an algorithm and its overrides)."""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from daim_torchrl.algorithms import PRESETS
from daim_torchrl.config import to_dict

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")


@dataclass(frozen=True)
class Method:
    """A method to compare: an algorithm of ``daim_torchrl.algorithms.ALGORITHMS`` and its config overrides.

    ``overrides`` is a nested dict of recipe fields (``{"mainland": {"population_size": 50}}``), applied to the
    algorithm's defaults as a recipe's preset is; the problem, seed and budget come from the comparison.
    """

    algorithm: str
    overrides: dict[str, Any] = field(default_factory=dict)
    doc: str = ""


#: Method registry: name -> :class:`Method`. Baselines (MERL, IM, MRL) add theirs with :func:`register_method`.
METHODS: dict[str, Method] = {}


def register_method(name: str, algorithm: str, overrides: Mapping[str, Any] | None = None, *, doc: str = "",
                    replace: bool = False) -> Method:
    """Add method ``name``: ``algorithm`` run with ``overrides`` (a nested dict of recipe fields).

    Raises:
        ValueError: ``name`` is not a plain name (letters, digits, ``_.+-``) or is registered already (pass
            ``replace=True`` to redefine it).

    Examples:
        >>> m = register_method("ccea_p100", "ccea", {"mainland": {"population_size": 100}}, doc="CCEA's defaults")
        >>> METHODS["ccea_p100"].overrides["mainland"]
        {'population_size': 100}
        >>> del METHODS["ccea_p100"]
    """
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(f"method name must be letters, digits and _.+- (starting with a letter or digit), got {name!r}")
    if name in METHODS and not replace:
        raise ValueError(f"method {name!r} is registered already (replace=True redefines it)")
    method = Method(algorithm, copy.deepcopy(to_dict(dict(overrides or {}))), doc)
    METHODS[name] = method
    return method


register_method("daim", "daim", PRESETS["laptop"],
                doc="DA-IM, laptop preset: population 50, 5 elites, N = 10 generations per iteration")
# The mainland alone at DA-IM's own mainland settings (not CCEA's defaults, population 100 and 10 elites), so
# that the pair is the "DA-IM without islands" ablation: same population, elites, mutation, ranking and actor.
register_method("ccea", "ccea", {"mainland": copy.deepcopy(PRESETS["laptop"]["mainland"])},
                doc="the mainland alone (CCEA) at the daim method's mainland settings: population 50, 5 elites")
register_method("daim_fixes", "daim", PRESETS["laptop_fixes"],
                doc="DA-IM, laptop preset with issue 11's fixes (PRESETS['laptop_fixes'])")
register_method("daim_learners", "daim", PRESETS["laptop_learners"],
                doc="DA-IM, laptop_fixes with the learners' team trained and migrated every generation (PRESETS['laptop_learners'])")
register_method("ccea_fixes", "ccea", {"mainland": copy.deepcopy(PRESETS["laptop_fixes"]["mainland"]),
                                       "tie_break": PRESETS["laptop_fixes"]["tie_break"]},
                doc="the mainland alone at the daim_fixes method's mainland settings and ranking")
# MERL at its public code's values (MERLConfig's defaults) but its gradient steps: 1 TD3 step per frame per learner
# would be about 10 CPU hours per million frames here; 0.005 gives 37 steps per learner per 7,500-frame generation
# (docs/baselines.md).
register_method("merl", "merl", {"grad_steps_per_frame": 0.005},
                doc="MERL (its code's values), 0.005 TD3 steps per frame per learner")
# IM at IMConfig's defaults: the daim_fixes comparison's mainland and ranking, PPO islands (docs/baselines.md).
register_method("im", "im", {}, doc="IM, the Island Model: CCEA's mainland with per-class PPO islands on r_d")
# MRL at MRLConfig's defaults: 5 islands (DA-IM's paper), 4 species per class, PPO on the mixed reward.
register_method("mrl", "mrl", {}, doc="Malthusian RL: 5 islands of species with adaptive shares, PPO on the mixed reward")
