"""Diagnostics of DA-IM's mechanisms: does each part of Algorithms 2 and 4 do its job?

The paper's metrics (``metrics.py``: phi, EAV, coverage) say whether DA-IM learns; these say *why not*. Each is a
small vectorized function with a slow reference implementation in ``tests/test_diagnostics.py``;
:func:`daim_torchrl.algorithms.daim_diagnostics.daim_diagnostics` composes them into the ``diag/...`` metrics
that ``DAIM.step`` returns every iteration (so they reach the CSV and W&B with the rest):

* **Island products in elite teams** (Algorithm 4 line 7): Phi of theta^pg and theta^n, each played in elite
  teams by :meth:`Island.evaluate_policies <daim_torchrl.island.Island.evaluate_policies>`, next to the mean phi
  of the elite teams themselves.
* **Firing within reach** (:func:`ore_in_reach`, :func:`fire_rates`): how often a policy's class action fires
  (``fire > 0``, the env's rule) on states where an ore its class can act on is within observation range, for
  the island products and for the mainland's elite policies, on the same states of the elite trajectories.
* **Migration** (:func:`descends_from`, Algorithm 2 lines 14-15): how many of the mainland's elite policies are,
  or descend from, island products, by walking :attr:`Mainland.lineage <daim_torchrl.mainland.Mainland.lineage>`.
* **Ore transitions per class** of the best team (f_i, ``("team", "class_fitness")``), and their mean over the
  elite teams.

Definitions and metric names: ``docs/metrics.md`` ("Diagnostics").
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from daim_torchrl import keys
from daim_torchrl.envs.config import NUM_CLASSES, MiningRules
from daim_torchrl.policies import ActorConfig, PolicyPool

__all__ = [
    "actable_kinds",
    "descends_from",
    "fire_rates",
    "migration_counts",
    "ore_in_reach",
    "reach_states",
]

#: Most states per class the firing diagnostics are measured on (an even stride through the candidates).
MAX_REACH_STATES = 512


def actable_kinds(rules: MiningRules) -> torch.Tensor:
    """Which ore kinds each class can act on at the stage its ore sensor sees (``envs/config.py`` tables).

    Class ``c``'s ore sensor counts only ores at its stage ``act_stage[c]`` (``rules.senses``); an ore of kind
    ``k`` there is *actable* by ``c`` when ``c`` takes part in its next transition, ``required[k, act_stage[c],
    c]``, alone or with another class (CIM's gold counts for excavators and drillers, although r_d ignores it).

    Args:
        rules: the problem's rule tables (``MiningEnv.rules`` or :func:`~daim_torchrl.envs.config.mining_rules`).

    Returns:
        ``(3, num_kinds)`` bool. CM: the identity's first column (every class acts on its stage of the one
        kind); CIM: excavators iron and gold, drillers calcite and gold, refiners every kind.
    """
    required = rules.required  # (kinds, stages, 3)
    stages = required.shape[1]
    class_index = torch.arange(NUM_CLASSES, device=required.device)
    stage = rules.act_stage.to(required.device)
    acts = required[:, stage.clamp(max=stages - 1), class_index]  # (kinds, 3): required[k, stage[c], c]
    return (acts & (stage < stages)).T.contiguous()


def ore_within(
    observation: torch.Tensor, class_index: torch.Tensor | int, actable: torch.Tensor, values: torch.Tensor, radius: float
) -> torch.Tensor:
    """Whether an ore the observer's class can act on lies within ``radius`` (>= 1) of it, read off the state.

    One ore of kind k at distance d contributes ``v_k / max(d, 1)`` to its quadrant's density (equation 3), which
    is ``>= v_k / radius`` exactly when ``d <= radius``. Two ores of one kind in one quadrant add up, so the test
    can also hold for two ores both a little farther (a false positive; ores of one kind are far apart on the
    default maps).

    Args:
        observation, class_index, actable: as :func:`ore_in_reach`.
        values: ``(num_kinds,)`` ore values v_k (``MiningConfig.ore_values``).
        radius: the distance, e.g. ``MiningConfig.interaction_radius``.

    Returns:
        ``(...)`` bool.
    """
    if not radius >= 1.0:
        raise ValueError(f"radius must be >= 1 (the density floor), got {radius!r}")
    ores = _ore_densities(observation, actable)
    threshold = torch.as_tensor(values, dtype=ores.dtype, device=ores.device).unsqueeze(-1) / radius  # (kinds, 1)
    return _any_actable((ores >= threshold * (1 - 1e-6)).any(-1), class_index, actable)


def ore_in_reach(observation: torch.Tensor, class_index: torch.Tensor | int, actable: torch.Tensor) -> torch.Tensor:
    """Whether an ore the observer's class can act on lies within its observation range, read off the state.

    The ore part of an observation (equation 3) holds, per ore kind and quadrant, ``sum v_k / max(d, 1)`` over
    the ores of that kind at the stage the observer's class acts on within its observation radius (8 to 12
    units), 0 when there is none (``MiningEnv._observe``). So the state itself says exactly whether such an ore
    is in view; it does not say whether it is within ``interaction_radius`` (3 units), which would need
    positions that replay rows and trajectories do not store. "Within reach" here is therefore "in view": the
    states where firing soon can matter, a superset of those where firing now advances an ore.

    Args:
        observation: ``(..., obs_dim)`` states, ``obs_dim = 4 * (3 + num_kinds)``.
        class_index: the observer's class, an int or a ``(...)`` int64 tensor (one class per state).
        actable: ``(3, num_kinds)`` bool, :func:`actable_kinds`.

    Returns:
        ``(...)`` bool.
    """
    return _any_actable((_ore_densities(observation, actable) > 0).any(-1), class_index, actable)


def _ore_densities(observation: torch.Tensor, actable: torch.Tensor) -> torch.Tensor:
    """The ore part of ``observation`` (..., obs_dim) as (..., num_kinds, 4 quadrants), its size checked."""
    num_kinds = actable.shape[1]
    if observation.shape[-1] != 4 * (NUM_CLASSES + num_kinds):
        raise ValueError(
            f"observation must have obs_dim = 4 * (3 + {num_kinds}) = {4 * (NUM_CLASSES + num_kinds)}, "
            f"got shape {tuple(observation.shape)}"
        )
    return observation[..., 4 * NUM_CLASSES :].unflatten(-1, (num_kinds, 4))


def _any_actable(per_kind: torch.Tensor, class_index: torch.Tensor | int, actable: torch.Tensor) -> torch.Tensor:
    """(...) bool: ``per_kind`` (..., num_kinds) holds for some kind the observer's class ``class_index`` acts on."""
    class_index = torch.as_tensor(class_index, dtype=torch.long, device=per_kind.device)
    return (per_kind & actable.to(per_kind.device)[class_index]).any(-1)


def reach_states(
    trajectories: TensorDictBase, class_index: int, actable: torch.Tensor, max_states: int = MAX_REACH_STATES
) -> tuple[torch.Tensor, int, int]:
    """The valid states of class ``class_index``'s slots with an actable ore in view (:func:`ore_in_reach`).

    Deterministic (no random draw, so the diagnostics consume nothing of any component's random stream): all
    such states in storage order, or ``max_states`` of them at an even stride when there are more.

    Args:
        trajectories: batch dims ``(*B)`` with ``("agents", "observation")`` ``(*B, obs_dim)``, ``"valid"`` and
            ``("agents", "class")`` broadcastable to ``(*B)``, e.g. the elite teams' ``evaluate_teams``
            trajectories ``(num_teams, E, team_size, T)``.
        class_index: the class.
        actable: ``(3, num_kinds)`` bool, :func:`actable_kinds`.
        max_states: most states returned (>= 1).

    Returns:
        ``(m, obs_dim)`` states, the number of valid states of the class with an actable ore in view (``m``
        before the cap) and the number of valid states of the class.
    """
    if isinstance(max_states, bool) or not isinstance(max_states, int) or max_states < 1:
        raise ValueError(f"max_states must be an integer >= 1, got {max_states!r}")
    batch = trajectories.batch_size
    obs = trajectories.get(keys.OBSERVATION).reshape(-1, trajectories.get(keys.OBSERVATION).shape[-1])
    valid = torch.broadcast_to(trajectories.get(keys.VALID).to(torch.bool), batch).reshape(-1)
    of_class = torch.broadcast_to(trajectories.get(keys.AGENT_CLASS) == class_index, batch).reshape(-1)
    own = valid & of_class
    candidates = obs[own & ore_in_reach(obs, class_index, actable)]
    n = candidates.shape[0]
    if n > max_states:
        candidates = candidates[torch.arange(max_states, device=obs.device) * n // max_states]
    return candidates, n, int(own.sum())


@torch.no_grad()
def fire_rates(flat: torch.Tensor, actor_cfg: ActorConfig, states: torch.Tensor) -> torch.Tensor:
    """Fraction of ``states`` on which each policy fires (third action output ``> 0``, ``MiningEnv``'s rule).

    All policies are evaluated on all states in one batched forward (:class:`~daim_torchrl.policies.PolicyPool`).

    Args:
        flat: ``(n, P)`` flat parameter vectors of actors of architecture ``actor_cfg``.
        actor_cfg: their architecture (``action_dim`` 3: ``(dx, dy, fire)``).
        states: ``(m, obs_dim)``.

    Returns:
        ``(n,)`` float32 in [0, 1]; NaN for every policy when ``m == 0``.
    """
    if flat.dim() != 2 or states.dim() != 2 or states.shape[1] != actor_cfg.obs_dim:
        raise ValueError(
            f"flat must be (n, P) and states (m, {actor_cfg.obs_dim}), got {tuple(flat.shape)}, {tuple(states.shape)}"
        )
    n, m = flat.shape[0], states.shape[0]
    if n == 0 or m == 0:
        return torch.full((n,), math.nan, device=flat.device)
    pool = PolicyPool(actor_cfg, n, device=flat.device)
    pool.add(flat)
    policies = pool.gather(torch.arange(n, device=flat.device))
    actions = policies(states.to(flat.device, torch.float32).unsqueeze(1).expand(m, n, -1))  # (m, n, 3)
    return (actions[..., 2] > 0).float().mean(0)


def migration_counts(
    classes: torch.Tensor, uids: torch.Tensor, lineage, migrants: torch.Tensor, class_names, label: str
) -> dict[str, float]:
    """Per class, of the elite teams ``classes`` / ``uids`` (e, S): ``diag/migration/<class>/elite_policies``, the
    distinct policies, and ``diag/migration/<class>/from_<label>``, how many of them are, or descend from, one of
    ``migrants`` (uids) in ``lineage`` (:func:`descends_from`). MERL's learners' team and IM's islands."""
    out = {}
    for c, name in enumerate(class_names):
        elite_uids = torch.unique(uids[classes == c])
        descends = descends_from(elite_uids, lineage["uid"], lineage["parent_uid"], migrants)
        out[f"diag/migration/{name}/elite_policies"] = float(elite_uids.numel())
        out[f"diag/migration/{name}/from_{label}"] = float(descends.sum())
    return out


def descends_from(
    query: torch.Tensor, uid: torch.Tensor, parent_uid: torch.Tensor, marked: torch.Tensor
) -> torch.Tensor:
    """Whether each ``query`` policy is, or descends from, a ``marked`` policy (e.g. an island product).

    Pointer jumping over the lineage (``Mainland.lineage``): every uid points to its parent; after round ``r``
    each uid knows whether a marked policy lies among its ancestors at distance ``< 2^r`` and points to its
    ancestor at distance ``2^r``. A parent always has a smaller uid than its child (uids are drawn from one
    increasing counter), so the lineage is a forest of depth below the number of uids ``U``, and at most
    ``ceil(log2(U)) + 1`` rounds of ``O(U)`` vectorized work are needed (the loop stops as soon as every
    pointer has left the forest). A parent uid that has no lineage row (the DDPG lineage's own uid, -1) ends a
    path.

    Args:
        query: ``(n,)`` int64 uids.
        uid: ``(L,)`` int64 lineage uids (unique). parent_uid: ``(L,)`` int64, ``-1`` for none.
        marked: ``(k,)`` int64 uids to look for (any of them, in or outside the lineage).

    Returns:
        ``(n,)`` bool.
    """
    device = query.device
    uid, parent_uid, marked = uid.to(device), parent_uid.to(device), marked.to(device)
    parts = [t.max().reshape(1) for t in (query, uid, parent_uid, marked) if t.numel()]
    size = int(torch.cat(parts).max()) + 1 if parts else 0
    if query.numel() == 0 or marked.numel() == 0 or size <= 0:
        return torch.zeros(query.shape, dtype=torch.bool, device=device)
    none = size  # a sentinel node past every uid: its own parent, never marked
    pointer = torch.full((size + 1,), none, dtype=torch.long, device=device)
    pointer[uid] = torch.where(parent_uid >= 0, parent_uid, torch.full_like(parent_uid, none))
    flag = torch.zeros(size + 1, dtype=torch.bool, device=device)
    flag[marked[marked >= 0]] = True
    flag[none] = False
    for _ in range(math.ceil(math.log2(size + 1)) + 1):
        if bool((pointer == none).all()):
            break
        flag = flag | flag[pointer]
        pointer = pointer[pointer]
    out = torch.zeros(query.shape, dtype=torch.bool, device=device)
    inside = (query >= 0) & (query < size)
    out[inside] = flag[query[inside]]
    return out
