"""Algorithm 3's operators, stateless and batched: rank (line 4), select parents (lines 6-7), crossover (line 8),
mutate (line 9: which slots, then the perturbation of flat parameter vectors). :class:`~daim_torchrl.mainland.
Mainland` composes them in ``tell``; each also works on its own (any flat vectors, any team tensors)."""

from __future__ import annotations

import math
from typing import Literal, Protocol

import torch
from tensordict import TensorDictBase

from daim_torchrl import keys
from daim_torchrl.policies.pool import _all_finite
from daim_torchrl.teams import TeamBatch


class MutationSettings(Protocol):
    """The mutation fields the operators read (``MainlandConfig`` has them all)."""

    mutation_prob: float
    mutation_frac: float
    mutation_std: float
    mutation_unit: Literal["slot", "team_policy"]
    noise: Literal["additive", "proportional"]
    super_mutation_prob: float
    super_mutation_std: float
    reset_prob: float
    weight_limit: float
    max_redraws: int


def perturb(
    flat: torch.Tensor,
    config: MutationSettings,
    generator: torch.Generator | None = None,
    *,
    inplace: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Perturb every row of ``flat`` (k, P) of finite parents: each parameter with probability ``m_f``.

    A perturbed parameter gets Gaussian noise (``mutation_std``; ``super_mutation_std`` with probability
    ``super_mutation_prob``), or is reset to N(0, 1) with probability ``reset_prob``, then is clamped to
    ``weight_limit``. Noise is only drawn for the perturbed parameters, and only they are checked for
    finiteness (parents are finite: pools reject non-finite policies).

    Args:
        flat: (k, P) parents.
        config: mutation settings.
        generator: randomness.
        inplace: write the children into ``flat`` (saves a copy when the caller owns ``flat``).

    Returns:
        children (k, P) and ok (k,) bool: False for rows still non-finite after ``max_redraws`` redraws
        (their children rows are the unchanged parents).
    """
    child = flat if inplace else flat.clone()
    ok = torch.ones(flat.shape[0], dtype=torch.bool, device=flat.device)
    todo = None  # rows still to draw (None: all of them)
    for attempt in range(config.max_redraws + 1):
        rows_flat = flat if todo is None else flat[todo]
        idx, new = _perturb_once(rows_flat, config, generator)  # idx: linear positions in rows_flat
        if todo is None and _all_finite([new]):
            child.view(-1).index_copy_(0, idx, new)  # the usual case: write every draw, done
            return child, ok
        finite = torch.isfinite(new)
        P = rows_flat.shape[1]
        rows, cols = idx // P, idx % P
        n = rows_flat.shape[0]
        bad_rows = torch.zeros(n, dtype=torch.bool, device=flat.device)
        bad_rows[rows[~finite]] = True
        keep = ~bad_rows[rows]
        here = torch.arange(n, device=flat.device) if todo is None else todo
        # Rows to redraw are never written, so they still hold their parents even when ``inplace``.
        child[here[rows[keep]], cols[keep]] = new[keep]
        todo = here[bad_rows]
        if todo.numel() == 0:
            break
        if attempt == config.max_redraws:
            ok[todo] = False
    return child, ok


def _hit_positions(
    n: int, p: float, generator: torch.Generator | None, device: torch.device, *, draws: int | None = None
) -> torch.Tensor:
    """Positions (m,), ascending, of the hits among ``n`` independent Bernoulli(``p``) trials: which entries of a
    row-major (k, P) block of flat policies a mutation perturbs (m_f of Algorithm 3 line 9; ``n = k * P``).

    Geometric skipping: the gaps between hits are i.i.d. Geometric(p), ``1 + floor(log(1 - u) / log(1 - p))``, so
    about ``n * p`` uniforms are drawn instead of n (docs/performance.md); the law is that of
    ``(torch.rand(n) < p).nonzero()`` up to float32 rounding. ``draws``: gaps per round (default: mean plus 6
    standard deviations, so a second round is rare; any value gives the same law).
    """
    if n == 0 or p <= 0.0:
        return torch.zeros(0, dtype=torch.long, device=device)
    if p >= 1.0:
        return torch.arange(n, device=device)
    if draws is None:
        draws = math.ceil(n * p + 6.0 * math.sqrt(n * p * (1.0 - p))) + 8
    log_q = math.log1p(-p)
    last = -1  # position of the last hit drawn so far
    found = []
    while True:
        u = torch.rand(draws, generator=generator, device=device)
        # Geometric(p) on {1, 2, ...}: the quotient is >= 0, so truncation by long() is floor.
        pos = torch.log1p(u.neg_()).div_(log_q).long().add_(1).cumsum_(0).add_(last)
        inside = int(torch.searchsorted(pos, n))  # pos is ascending: the hits in [0, n) are a prefix
        found.append(pos[:inside])
        if inside < draws:
            break
        last = int(pos[-1])
    return found[0] if len(found) == 1 else torch.cat(found)


def _perturb_once(flat: torch.Tensor, config: MutationSettings, generator: torch.Generator | None):
    """Draw one perturbation of ``flat`` (k, P): returns the hit positions (m,) in ``flat.reshape(-1)`` (row
    major, ascending; :func:`_hit_positions`) and their new values (m,)."""
    device = flat.device
    idx = _hit_positions(flat.numel(), config.mutation_frac, generator, device)
    base = flat.reshape(-1).index_select(0, idx)
    m = base.numel()
    reset = None
    if config.super_mutation_prob > 0 or config.reset_prob > 0:
        u = torch.rand(m, generator=generator, device=device)
        std = torch.where(u < config.super_mutation_prob, config.super_mutation_std, config.mutation_std)
        reset = (u >= config.super_mutation_prob) & (u < config.super_mutation_prob + config.reset_prob)
    else:
        std = config.mutation_std
    if config.noise == "proportional":
        std = base.abs() * std
    new = base + torch.randn(m, generator=generator, device=device) * std
    if reset is not None:
        new = torch.where(reset, torch.randn(m, generator=generator, device=device), new)
    return idx, new.clamp_(-config.weight_limit, config.weight_limit)


def _team_policy_units(
    slots: torch.Tensor, ids: torch.Tensor, team_size: int, prob: float, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Group flat ``slots`` (ascending) by (team, policy id); one Bernoulli(prob) draw per group.

    Returns:
        mutating: (n,) the first slot of each chosen group (ascending); followers: (f,) the chosen groups'
        other slots; leader: (f,) index into ``mutating`` of each follower's group.
    """
    flat_ids = ids.view(-1)[slots]
    key = (slots // team_size) * (int(flat_ids.max()) + 1 if slots.numel() else 1) + flat_ids
    groups, group_of = torch.unique(key, return_inverse=True)  # group_of: (n_slots,)
    chosen = torch.rand(groups.numel(), generator=generator, device=slots.device) < prob
    first = torch.full((groups.numel(),), slots.numel(), dtype=torch.long, device=slots.device)
    position = torch.arange(slots.numel(), device=slots.device)
    first = first.scatter_reduce(0, group_of, position, reduce="amin")
    is_first = torch.zeros(slots.numel(), dtype=torch.bool, device=slots.device)
    is_first[first] = True
    in_chosen = chosen[group_of]
    lead_pos = first[group_of]  # position of each slot's group leader
    mutating = slots[is_first & in_chosen]
    follow = in_chosen & ~is_first
    # leader index into `mutating`: the rank of the leader's position among the chosen leaders
    rank_of_pos = torch.cumsum((is_first & in_chosen).long(), 0) - 1
    return mutating, slots[follow], rank_of_pos[lead_pos[follow]]


def rank_teams(phi: torch.Tensor, tie_break: torch.Tensor | None = None) -> torch.Tensor:
    """The ranking of Algorithm 3 line 4: team indices, best first, by phi and then by the tie-break keys.

    The one ranking of the mainland: :meth:`Mainland.tell` keeps its first ``num_elites`` teams, and DA-IM reads
    the elites it archives and feeds to mu from the same order (:attr:`Generation.order`, returned by ``tell``). Stable sorts, least
    important key first, so the result is lexicographic in ``(phi, key_0, key_1, ...)``, all descending, and
    teams equal on every key keep their population order. Keys are compared in float32, as ``tell`` sees them.

    Args:
        phi: (num_teams,) team fitness.
        tie_break: ``None`` (phi alone, the paper's ranking), or (num_teams,) or (num_teams, k) secondary keys,
            most important first.

    Returns:
        (num_teams,) int64 order: ``order[0]`` is the best team.

    Examples:
        >>> rank_teams(torch.tensor([0.0, 1.0, 0.0]), torch.tensor([0.0, 0.0, 5.0])).tolist()
        [1, 2, 0]
    """
    phi = phi.float().reshape(-1)
    n = phi.numel()
    order = torch.arange(n, device=phi.device)
    keys_last_first = [] if tie_break is None else list(tie_break.float().reshape(n, -1).unbind(1))[::-1]
    for key in [*keys_last_first, phi]:
        order = order[torch.argsort(key[order], descending=True, stable=True)]
    return order


def tie_break_keys(result: TensorDictBase, rule: Literal["none", "transitions", "transitions_dense"]) -> torch.Tensor | None:
    """Secondary ranking keys for :func:`rank_teams` from an ``evaluate_teams`` result (``tie_break=`` rule).

    Returns:
        None ("none"), (num_teams, 1) the ore transitions ("transitions") or (num_teams, 2) transitions and the
        dense-reward return ("transitions_dense").
    """
    if rule == "none":
        return None
    transitions = result[keys.CLASS_FITNESS].sum(-1)
    if rule == "transitions":
        return transitions.unsqueeze(-1)
    return torch.stack([transitions, result[keys.DENSE_RETURN]], -1)


def select_parents(
    order: torch.Tensor, num_elites: int, n: int, tournament_size: int, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Algorithm 3 lines 6-7: ``n`` parent pairs, t_x ~ U(E) and t_y by a tournament over T - E.

    Args:
        order: (P,) the ranking of :func:`rank_teams`, best first; its first ``num_elites`` rows are E.
        num_elites: e; with e = 0 both parents come from the whole population.
        n: children to make (P - e).
        tournament_size: teams drawn per tournament (with replacement); the best-ranked one wins.

    Returns:
        t_x (n,) and t_y (n,): rows of the ranked population.
    """
    P = order.numel()
    device = order.device
    rank = torch.empty_like(order)
    rank[order] = torch.arange(P, device=device)  # 0 = best
    elite_idx, rest_idx = order[:num_elites], order[num_elites:]
    parents_pool = elite_idx if num_elites > 0 else order
    t_x = parents_pool[torch.randint(parents_pool.numel(), (n,), generator=generator, device=device)]
    draws = rest_idx[torch.randint(rest_idx.numel(), (n, tournament_size), generator=generator, device=device)]
    t_y = draws.gather(1, rank[draws].argmin(1, keepdim=True)).squeeze(1)
    return t_x, t_y


def crossover(
    teams: TeamBatch,
    t_x: torch.Tensor,
    t_y: torch.Tensor,
    how: Literal["single_point", "class_blocks"],
    num_classes: int,
    generator: torch.Generator | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Algorithm 3 line 8: one child of each pair (t_x, t_y) of rows of ``teams`` (``MainlandConfig.crossover``).

    Returns:
        classes (n, S) and policy ids (n, S) of the children (ids into the pools ``teams`` index).
    """
    cx, ix, cy, iy = teams.classes[t_x], teams.policy_ids[t_x], teams.classes[t_y], teams.policy_ids[t_y]
    n, S = cx.shape
    if how == "class_blocks":
        from_y = torch.rand((n, num_classes), generator=generator, device=cx.device) < 0.5
        return class_block_crossover(cx, ix, cy, iy, from_y)
    if S > 1:
        cut = torch.randint(1, S, (n, 1), generator=generator, device=cx.device)
    else:
        cut = torch.ones(n, 1, dtype=torch.long, device=cx.device)
    return single_point_crossover(cx, ix, cy, iy, cut)


def single_point_crossover(
    classes_x: torch.Tensor, ids_x: torch.Tensor, classes_y: torch.Tensor, ids_y: torch.Tensor, cut: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Single-point crossover on the slot order: slots ``< cut`` from t_x, the rest (class and policy) from t_y.

    Args:
        classes_x, ids_x, classes_y, ids_y: (n, S) the parents' classes and policy ids.
        cut: (n, 1) cut points in [1, S].

    Examples:
        >>> cls, ids = single_point_crossover(torch.tensor([[0, 0, 1]]), torch.tensor([[5, 6, 7]]),
        ...                                   torch.tensor([[1, 2, 2]]), torch.tensor([[1, 2, 3]]), torch.tensor([[1]]))
        >>> cls.tolist(), ids.tolist()
        ([[0, 2, 2]], [[5, 2, 3]])
    """
    from_x = torch.arange(classes_x.shape[1], device=classes_x.device).unsqueeze(0) < cut  # (n, S)
    return torch.where(from_x, classes_x, classes_y), torch.where(from_x, ids_x, ids_y)


def mutation_units(
    slots: torch.Tensor, ids: torch.Tensor, team_size: int, config: MutationSettings, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """Algorithm 3 line 9's choice: which of one class's child ``slots`` (flat, ascending) get a mutated policy.

    ``mutation_unit="slot"``: each slot with probability m_p (followers and leader None). ``"team_policy"``: one
    draw per (team, policy) (:func:`_team_policy_units`); a chosen policy's other slots follow its first slot.

    Returns:
        mutating (n,) flat slots whose policies are mutated; followers (f,) and leader (f,) (see ``_breed``).
    """
    if config.mutation_unit == "slot":
        chosen = torch.rand(slots.numel(), generator=generator, device=slots.device) < config.mutation_prob
        return slots[chosen], None, None
    return _team_policy_units(slots, ids, team_size, config.mutation_prob, generator)


def class_block_crossover(
    classes_x: torch.Tensor,
    ids_x: torch.Tensor,
    classes_y: torch.Tensor,
    ids_y: torch.Tensor,
    from_y: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Class-block crossover of Algorithm 3 line 8 (``MainlandConfig.crossover="class_blocks"``), all children at once.

    The child keeps t_x's class of every slot (so its composition, slot order included, is t_x's). For each
    class ``c`` with ``from_y[j, c]``, the ``k``-th class-``c`` slot of child ``j`` (in slot order) takes the
    policy of t_y's ``(k mod m)``-th class-``c`` slot, ``m`` the number of class-``c`` slots of t_y (cycled when
    t_y has fewer than t_x); with ``m = 0``, or ``from_y[j, c]`` false, the slots of class ``c`` keep t_x's
    policies. A class's agents thus all come from one parent, and no class is ever lost.

    Args:
        classes_x, ids_x: (n, S) classes and policy ids of each child's first parent t_x (an elite).
        classes_y, ids_y: (n, S) classes and policy ids of each child's second parent t_y.
        from_y: (n, C) bool, ``C`` the number of classes: which classes child ``j`` takes from t_y.

    Returns:
        classes (n, S) (a copy of ``classes_x``) and policy ids (n, S) of the children.

    Examples:
        >>> cls, ids = class_block_crossover(torch.tensor([[0, 0, 1]]), torch.tensor([[5, 6, 7]]),
        ...                                  torch.tensor([[0, 1, 1]]), torch.tensor([[1, 2, 3]]),
        ...                                  torch.tensor([[False, True, False]]))   # class 1 from t_y
        >>> cls.tolist(), ids.tolist()
        ([[0, 0, 1]], [[5, 6, 2]])
    """
    S = classes_x.shape[1]
    C = from_y.shape[1]
    one_hot_x = torch.nn.functional.one_hot(classes_x, C)  # (n, S, C)
    occurrence = (one_hot_x.cumsum(1) * one_hot_x).sum(-1) - 1  # (n, S): k of each slot within its class
    count_y = torch.nn.functional.one_hot(classes_y, C).sum(1)  # (n, C)
    start_y = count_y.cumsum(1) - count_y  # (n, C): first position of each class in by_class_y
    slot = torch.arange(S, device=classes_y.device)
    by_class_y = (classes_y * S + slot).argsort(1)  # (n, S): t_y's slots grouped by class, slot order within
    m = count_y.gather(1, classes_x)  # (n, S): t_y's number of slots of each child slot's class
    pos = start_y.gather(1, classes_x) + occurrence % m.clamp(min=1)
    slot_y = by_class_y.gather(1, pos.clamp(max=S - 1))  # the clamp only touches slots with m = 0 (unused)
    take = from_y.gather(1, classes_x) & (m > 0)
    return classes_x.clone(), torch.where(take, ids_y.gather(1, slot_y), ids_x)


__all__ = ["MutationSettings", "class_block_crossover", "crossover", "mutation_units", "perturb", "rank_teams",
           "select_parents", "single_point_crossover", "tie_break_keys"]
