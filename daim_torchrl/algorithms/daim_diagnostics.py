"""The ``diag/...`` metrics of one DA-IM iteration, composed from :mod:`daim_torchrl.diagnostics`."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase

from daim_torchrl import keys
from daim_torchrl.diagnostics import MAX_REACH_STATES, actable_kinds, descends_from, fire_rates, reach_states
from daim_torchrl.envs.config import MiningRules
from daim_torchrl.island import Island
from daim_torchrl.lineage import Lineage
from daim_torchrl.policies import PolicyPool


def _mean(values: torch.Tensor) -> float:
    return float(values.float().mean()) if values.numel() else math.nan


def daim_diagnostics(
    class_names: Sequence[str], rules: MiningRules, islands: Sequence[Island], lineage: Lineage,
    last: TensorDictBase, pools: Sequence[PolicyPool], elite_rows: torch.Tensor, *, max_states: int = MAX_REACH_STATES,
) -> dict[str, float]:
    """The ``diag/...`` metrics of one DA-IM iteration (names and formulas: ``docs/metrics.md``).

    Read-only: it draws no random number and changes no state, so a run with and without it is the same run.
    A value that is undefined this iteration (no state within reach) is left out, not NaN.

    Args:
        class_names: the env's class names; rules: its :class:`MiningRules` (which class acts on which ore).
        islands: the islands that have just stepped (their ``last_product_*`` are this iteration's products for
            every class present in the elite teams).
        lineage: the run's :class:`Lineage` (the island products are its ``island_pg`` / ``island_es`` rows).
        last: the last generation's ``evaluate_teams`` result (``phi``, ``("team", "class_fitness")``,
            ``("agents", "class" | "policy_id" | "policy_uid")``, ``trajectories``), batch ``(population_size,)``.
        pools: the pools ``last``'s policy ids index.
        elite_rows: ``(e,)`` rows of ``last``'s elite teams, best first (as ``Mainland.tell`` ranked them).
    """
    names = class_names
    actable = actable_kinds(rules)
    actor_cfg = islands[0].actor
    phi = last[keys.PHI][elite_rows]
    classes = last[keys.AGENT_CLASS][elite_rows]  # (e, S)
    ids, uids = last[keys.POLICY_ID][elite_rows], last[keys.POLICY_UID][elite_rows]
    trajectories = last[keys.TRAJECTORIES][elite_rows]
    class_fitness = last[keys.CLASS_FITNESS][elite_rows]  # (e, 3)
    products = lineage.uids_of("island_pg", "island_es")
    migrants = lineage.uids_of("learner")  # DAIMConfig.learners_team's teams (none by default)
    out: dict[str, float] = {"diag/phi/elite_mean": _mean(phi)}
    for island in islands:
        c, name = island.class_index, names[island.class_index]
        out[f"diag/best_team/{name}/transitions"] = float(class_fitness[0, c])
        out[f"diag/elite_teams/{name}/transitions"] = _mean(class_fitness[:, c])
        in_class = classes == c
        if not bool(in_class.any()):  # the class's island did not step this iteration
            continue
        out[f"diag/phi/{name}/elite_teams"] = _mean(phi[in_class.any(1)])
        states, in_reach, total = reach_states(trajectories, c, actable, max_states)
        out[f"diag/reach/{name}/share"] = in_reach / total if total else math.nan
        elite_ids = torch.unique(ids[in_class])
        out[f"diag/fire/{name}/elites"] = _mean(fire_rates(pools[c].get_flat(elite_ids), actor_cfg, states))
        if island.last_product_params is not None:
            rates = fire_rates(island.last_product_params, actor_cfg, states)
            out[f"diag/fire/{name}/pg"], out[f"diag/fire/{name}/es"] = float(rates[0]), float(rates[1])
            out[f"diag/phi/{name}/pg"] = float(island.last_product_phi[0])
            out[f"diag/phi/{name}/es"] = float(island.last_product_phi[1])
        elite_uids = torch.unique(uids[in_class])
        direct = torch.isin(elite_uids, products)
        descends = descends_from(elite_uids, lineage["uid"], lineage["parent_uid"], products)
        out[f"diag/migration/{name}/elite_policies"] = float(elite_uids.numel())
        out[f"diag/migration/{name}/island_products"] = float(direct.sum())
        out[f"diag/migration/{name}/from_island"] = float(descends.sum())
        if migrants.numel():
            from_learner = descends_from(elite_uids, lineage["uid"], lineage["parent_uid"], migrants)
            out[f"diag/migration/{name}/from_learner"] = float(from_learner.sum())
    # An undefined value (no state within reach, no elite team) is left out rather than logged as NaN.
    return {k: v for k, v in out.items() if not math.isnan(v)}


__all__ = ["daim_diagnostics"]
