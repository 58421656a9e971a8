"""The methods a comparison runs: :data:`METHODS`, name -> :class:`Method` (an algorithm and its overrides)."""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from daim_torchrl.algorithms import PRESETS
from daim_torchrl.config import merge, to_dict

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


# DA-IM as the recipes run it (PRESETS["daim"]) and the paper's algorithm at laptop scale.
register_method("daim", "daim", PRESETS["daim"],
                doc="DA-IM, the recipes' default (preset daim): daim_fixes with the islands' learners trained on "
                    "the learner reward and migrated as one team every generation")
register_method("daim_paper", "daim", PRESETS["daim_paper"],
                doc="DA-IM as the paper writes it, at laptop scale (laptop): population 50, 5 elites, N = 10")
# The mainland alone at DA-IM's own mainland settings and ranking (not CCEA's defaults, population 100 and 10
# elites), so that the pair is the "DA-IM without islands" ablation: same population, elites, mutation, ranking.
register_method("ccea", "ccea", {"mainland": copy.deepcopy(PRESETS["daim_fixes"]["mainland"]),
                                 "tie_break": PRESETS["daim_fixes"]["tie_break"]},
                doc="the mainland alone (CCEA) at daim's mainland settings and ranking")
register_method("ccea_paper", "ccea", {"mainland": copy.deepcopy(PRESETS["daim_paper"]["mainland"])},
                doc="the mainland alone at daim_paper's mainland settings")
#: DA-IM's learner reward (learner_reward.RewardConfig: the firing term and the transition bonus on r_d), the one
#: daim's islands train on, for the other methods that have learners.
REWARD = dict(PRESETS["daim"]["island"]["reward"])
register_method("learners_team", "learners_team", {"reward": REWARD},
                doc="the learners' team alone on daim's learner reward: no mainland, no islands' search")
register_method("daim_fixes", "daim", PRESETS["daim_fixes"],
                doc="DA-IM, daim_paper with the mainland and island fixes (preset daim_fixes), no learners' team")
#: Old method names and the names they now stand for: the saved data of docs/data/ keeps its names.
ALIASES = {"daim_learners": "daim", "ccea_fixes": "ccea"}
for _old, _new in ALIASES.items():
    register_method(_old, METHODS[_new].algorithm, METHODS[_new].overrides, doc=f"alias of {_new}")
# The ablation of daim: one part removed at a time (docs/results.md).
register_method("daim_no_diversity", "daim", merge(PRESETS["daim"], {"island": {"es_steps": 0}}),
                doc="daim without the islands' diversity search: the ES takes no step (theta^n is its start, an elite)")
register_method("daim_no_alignment", "daim",
                merge(PRESETS["daim"], {"alignment": {"alpha": 0.0, "init": "uniform"}}),
                doc="daim with mu held uniform (alpha = 0): no team-composition alignment")
register_method("daim_no_bonus", "daim", merge(PRESETS["daim"], {"island": {"reward": {"transition_bonus": 0.0}}}),
                doc="daim without the transition bonus in the learner reward")
register_method("daim_no_fire", "daim", merge(PRESETS["daim"], {"island": {"reward": {"fire_bonus": 0.0}}}),
                doc="daim without the firing term in the learner reward (the fire output learned from r_d)")
register_method("daim_no_team", "daim", merge(PRESETS["daim"], {"learners_team": {"episodes": 0}}),
                doc="daim without the learners' team trained and migrated every generation")
# MERL at its public code's values (MERLConfig's defaults) but its gradient steps: 1 TD3 step per frame per learner
# would be about 10 CPU hours per million frames here; 0.005 gives 37 steps per learner per 7,500-frame generation
# (docs/baselines.md).
register_method("merl", "merl", {"grad_steps_per_frame": 0.005},
                doc="MERL (its code's values), 0.005 TD3 steps per frame per learner")
#: daim's learner reward and its tie-break.
SHAPED = {"reward": REWARD, "tie_break": PRESETS["daim_fixes"]["tie_break"]}
# MERL on daim's learner reward, unscaled, with gradient steps that let its learners learn (DDPG's learning rates,
# tau and discount, batch 256, 0.03 TD3 steps per frame, noise 0.3; docs/baselines.md).
register_method("merl_shaped", "merl", {**SHAPED, "reward_scale": 1.0, "grad_steps_per_frame": 0.03,
                                        "learner_noise": 0.3, "replay": {"batch_size": 256},
                                        "learner": {"actor_lr": 1e-4, "critic_lr": 1e-3, "tau": 0.005, "gamma": 0.99}},
                doc="MERL on daim's learner reward and tie-break, 0.03 TD3 steps per frame with DDPG's rates")
# IM at IMConfig's defaults: the daim_fixes comparison's mainland and ranking, PPO islands (docs/baselines.md).
register_method("im", "im", {}, doc="IM, the Island Model: CCEA's mainland with per-class PPO islands on r_d")
register_method("im_shaped", "im", dict(SHAPED), doc="IM on daim's learner reward and tie-break")
# MRL at MRLConfig's defaults: 5 islands (DA-IM's paper), 4 species per class, PPO on the mixed reward.
register_method("mrl", "mrl", {}, doc="Malthusian RL: 5 islands of species with adaptive shares, PPO on the mixed reward")
# MRL's species on daim's learner reward: r_d (team_weight 0) with the firing term and the transition bonus; MRL
# has no mainland ranking, so no tie-break.
register_method("mrl_shaped", "mrl", {"team_weight": 0.0, "reward": REWARD},
                doc="MRL's species on daim's learner reward (r_d with the firing term and transition bonus)")
