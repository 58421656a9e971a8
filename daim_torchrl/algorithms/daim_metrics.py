"""The metrics one DA-IM iteration logs (``DAIM.step``'s return), read from the run after lines 10-15.

``island/<class>/...`` (each stepped island's step), ``alignment/f|mu/<class>`` and ``alignment/entropy`` (line
13), ``eval/eav/<class>`` (Table 1's EAV of the elite archives), ``diag/...`` (:mod:`daim_torchrl.algorithms.
daim_diagnostics`; the learners' team's, under ``learners_team``), ``mainland/best_phi`` and
``mainland/best_phi_so_far``, ``time/...`` (wall-clock, not reproducible) and the islands runner's own
(``distributed/...`` under Ray). docs/metrics.md lists them.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.algorithms.daim_diagnostics import daim_diagnostics
from daim_torchrl.mainland import Generation
from daim_torchrl.metrics import eav_per_class, states_from_trajectories


def iteration_metrics(daim, last: TensorDict, told: Generation, update: dict, stepped: list, timings: dict,
                      learner_log: dict[str, list[float]]) -> dict[str, float]:
    """The iteration's metrics.

    Args:
        daim: the run (``DAIM``), after line 15.
        last: the last mainland generation's ``evaluate_teams`` result; told: its :class:`Generation`.
        update: line 13's ``TeamComposition.update`` result (``f``, ``mu``, ``entropy``).
        stepped: every stepped island's :class:`~daim_torchrl.algorithms.daim_islands.IslandOutcome`.
        timings: the iteration's wall-clock parts (``time/...``).
        learner_log: the learners' team's per-generation ``phi`` and its migrants' ``rank`` this iteration.
    """
    names = daim.env.config.class_names
    metrics: dict[str, float] = {}
    timings = dict(timings)
    for outcome in stepped:
        name = names[outcome.class_index]
        timings[f"time/island/{name}/total"] = outcome.seconds
        for k, v in outcome.metrics.items():
            if k.startswith("time_"):  # wall-clock: grouped under time/ (not reproducible across runs)
                timings[f"time/island/{name}/{k[len('time_'):]}"] = v
            else:
                metrics[f"island/{name}/{k}"] = v
    metrics.update({f"alignment/f/{name}": float(update["f"][c]) for c, name in enumerate(names)})
    metrics.update({f"alignment/mu/{name}": float(update["mu"][c]) for c, name in enumerate(names)})
    metrics["alignment/entropy"] = update["entropy"]
    if daim.config.eav_states:
        metrics.update(eav_metrics(daim, last, told.elite_rows))
    metrics.update(daim_diagnostics(names, daim.env.rules, daim.islands, daim.lineage, last, told.pools, told.elite_rows))
    metrics.update(timings)
    if daim.config.learners_team.episodes:
        metrics["diag/generation_learners/phi"] = sum(learner_log["phi"]) / max(len(learner_log["phi"]), 1)
        if learner_log["rank"]:
            metrics["diag/generation_learners/migrant_rank"] = sum(learner_log["rank"]) / len(learner_log["rank"])
            metrics["diag/generation_learners/migrant_best_rank"] = min(learner_log["rank"])
    metrics["mainland/best_phi"] = float(last[keys.PHI].max())
    metrics["mainland/best_phi_so_far"] = daim.best_phi
    metrics.update(daim.islands_runner.metrics())
    return metrics


def eav_metrics(daim, last: TensorDict, elite_rows: torch.Tensor) -> dict[str, float]:
    """Per-class EAV of the elite archives on ``eav_states`` states from the elite teams' trajectories (Table 1),
    drawn with the run's ``metrics_generator``."""
    phi = last[keys.PHI]
    trajectories = last[keys.TRAJECTORIES][elite_rows]
    names = daim.env.config.class_names
    states = []
    for c in range(len(names)):
        try:
            states.append(states_from_trajectories(trajectories, c, daim.config.eav_states, daim.metrics_generator))
        except ValueError:
            states.append(torch.zeros(0, daim.env.config.obs_dim, device=phi.device))
    eav = eav_per_class([i.elite for i in daim.islands], daim.islands[0].actor, states,
                        generator=daim.metrics_generator)
    return {f"eval/eav/{name}": float(eav[c]) for c, name in enumerate(names)}


__all__ = ["eav_metrics", "iteration_metrics"]
