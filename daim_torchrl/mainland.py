"""The mainland: a cooperative coevolutionary algorithm (CCEA) over a population of teams (Algorithm 3).

The mainland speaks ask/tell and never touches the environment (evaluation is
:func:`daim_torchrl.rollout.evaluate_teams`)::

    teams = mainland.ask()                      # the current population, a TeamBatch
    result = evaluate_teams(env, mainland.pools, teams)
    told = mainland.tell(result["phi"])          # rank, elites, crossover, mutation (lines 4-11)

Policies live in one :class:`~daim_torchrl.policies.PolicyPool` per class, owned by the mainland. Mutated
policies are new pool entries; after every ``tell`` the pools are compacted to the policies the new population
uses, so read ``mainland.pools`` again after each ``tell``. Every policy also carries a ``uid`` that never
changes or repeats, and ``mainland.lineage`` (:class:`~daim_torchrl.lineage.Lineage`) records ``(uid, parent_uid, class,
generation, origin)`` of each policy ever created (the phylogenetic tree of Figure 5 needs it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Literal

import torch

from daim_torchrl.lineage import Lineage
from daim_torchrl.operators import (
    crossover,
    mutation_units,
    perturb,
    rank_teams,
    select_parents,
)
from daim_torchrl.policies import ActorConfig, ModulePool, PolicyPool
from daim_torchrl.teams import TeamBatch
from daim_torchrl.validation import Validated, param


@dataclass
class MainlandConfig(Validated):
    """Hyperparameters of the mainland (Algorithm 3). Paper values where the paper gives them."""

    population_size: int = param(100, ge=2)
    """|T|, teams in the population. Paper: not given; 100 is the size of the issue's speed target."""
    num_elites: int = param(10, ge=0)
    """e, top teams kept unchanged (line 5). Paper: not given; 10% of the population."""
    tournament_size: int = param(2, ge=1)
    """Non-elite parent t_y of each crossover is the fittest of this many uniform draws from T - E (binary
    tournament, section 3.1); 1 gives Algorithm 3's plain U(T - E)."""
    crossover: Literal["single_point", "class_blocks"] = "single_point"
    """Crossover of Algorithm 3 line 8 (the paper does not define it). "single_point": a cut k ~ U{1..S-1} on the
    slot order; the child takes slots [0, k) (class and policy) from t_x and [k, S) from t_y, so a child of
    parents with different compositions can have a third composition and can lose a class. "class_blocks": the
    child keeps t_x's class of every slot, and for each class independently (probability 1/2) takes that class's
    policies from t_y instead (t_y's slots of the class in slot order, cycled when t_y has fewer; t_x's own when
    t_y has none), :func:`class_block_crossover` (docs/mainland.md)."""
    init_scale: float = param(1.0, gt=0)
    """The initial population's weights and biases are PyTorch's default ``nn.Linear`` draw times this (paper:
    not given). 1 is the default init, whose random policies move at about 7% of the top speed."""
    mutation_prob: float = param(0.6, ge=0, le=1)
    """m_p: probability that a policy of a new team is mutated (paper 4.4.2)."""
    mutation_unit: Literal["slot", "team_policy"] = "slot"
    """What one m_p draw mutates. "slot": each slot of a new team on its own (the paper's "each policy in the
    team"). "team_policy": the slots of one team holding the same policy are mutated together into one child,
    so a team whose class-i slots share a policy (``shared_init``, class-block crossover) keeps sharing it."""
    mutation_frac: float = param(0.15, ge=0, le=1)
    """m_f: each parameter of a mutated policy is perturbed with this probability (paper 4.4.2)."""
    mutation_std: float = param(0.02, ge=0, finite=False)
    """Standard deviation of the additive Gaussian perturbation. Paper: "Gaussian noise", scale not given; ours,
    chosen by measurement against 0.1 and MERL's proportional 0.1 (docs/mainland.md)."""
    noise: Literal["additive", "proportional"] = "additive"
    """"additive": w + N(0, mutation_std^2) (the paper's "Gaussian noise"). "proportional": MERL's code,
    w + N(0, (mutation_std * |w|)^2)."""
    super_mutation_prob: float = param(0.0, ge=0, le=1)
    """MERL code option, off by default: a perturbed parameter gets ``super_mutation_std`` noise instead (MERL
    uses 0.05)."""
    super_mutation_std: float = param(10.0, ge=0, finite=False)
    """Noise scale of a super-mutation (MERL 10, scaled by |w| in "proportional" mode)."""
    reset_prob: float = param(0.0, ge=0, le=1)
    """MERL code option, off by default: a perturbed parameter is reset to N(0, 1) instead (MERL 0.02)."""
    weight_limit: float = param(1e6, ge=0, finite=False)
    """Mutated parameters are clamped to [-weight_limit, weight_limit] (MERL's ``weight_magnitude_limit``)."""
    max_redraws: int = param(10, ge=0)
    """Mutations that produce non-finite parameters are redrawn up to this many times, then dropped (the slot
    keeps its unmutated parent): a non-finite policy never enters a team."""

    def check(self) -> None:
        if self.num_elites > self.population_size:
            self.fail("num_elites", f"an integer in [0, population_size={self.population_size}]")
        if self.super_mutation_prob + self.reset_prob > 1.0:
            self.fail("reset_prob", "such that super_mutation_prob + reset_prob <= 1")


@dataclass
class Generation:
    """One generation as :meth:`Mainland.tell` acted on it (Algorithm 3 lines 3-5): what callers read instead of
    re-ranking or keeping the pools of before ``tell``.

    Attributes:
        teams: the (P, S) told (asked) population; its policy ids index :attr:`pools`.
        pools: the per-class pools of the told population (``tell`` builds new ones for the next).
        phi: (P,) team fitness as told.
        order: (P,) the ranking (:func:`rank_teams`), best first.
        num_elites: e: ``order[:e]`` are the teams kept as elites.
        mutated: policies created for the next population.
        generation: the mainland's generation count after this ``tell``.
    """

    teams: TeamBatch
    pools: list[PolicyPool]
    phi: torch.Tensor
    order: torch.Tensor
    num_elites: int
    mutated: int
    generation: int

    @property
    def elite_rows(self) -> torch.Tensor:
        """(e,) rows of :attr:`teams` kept as elites, best first."""
        return self.order[: self.num_elites]

    def rank_of(self, row: int) -> int:
        """Where team ``row`` of :attr:`teams` ranked (0: best)."""
        return int((self.order == row).nonzero()[0, 0])

    @property
    def best_phi(self) -> float:
        return float(self.phi.max())

    @property
    def mean_phi(self) -> float:
        return float(self.phi.mean())

    def summary(self) -> dict[str, float]:
        """``best_phi``, ``mean_phi``, ``mutated``, ``generation`` as floats (metrics)."""
        return {"best_phi": self.best_phi, "mean_phi": self.mean_phi, "mutated": float(self.mutated),
                "generation": float(self.generation)}


class Mainland:
    """CCEA over teams with an ask/tell interface (Algorithm 3).

    Args:
        config: population size, elites, mutation.
        pools: one :class:`PolicyPool` per class holding every policy the population uses.
        population: the initial teams, ``config.population_size`` of them (Algorithm 2 line 6).
        generator: the mainland's own randomness (tournaments, crossover points, mutation).
        lineage: the run's :class:`~daim_torchrl.lineage.Lineage` (None: the mainland keeps and checkpoints its own).

    Examples:
        >>> import torch
        >>> from daim_torchrl.policies import ActorConfig
        >>> g = torch.Generator().manual_seed(0)
        >>> m = Mainland.random(MainlandConfig(population_size=8, num_elites=2), ActorConfig(obs_dim=24),
        ...                     composition=[0, 1, 2, 0, 1, 2], generator=g)
        >>> teams = m.ask()
        >>> told = m.tell(torch.rand(8, generator=g))
        >>> m.generation, len(m.ask())
        (1, 8)
    """

    def __init__(
        self,
        config: MainlandConfig,
        pools: Sequence[PolicyPool],
        population: TeamBatch,
        *,
        generator: torch.Generator | None = None,
        lineage: Lineage | None = None,
    ) -> None:
        if population.num_teams != config.population_size:
            raise ValueError(
                f"population has {population.num_teams} teams but config.population_size is {config.population_size}"
            )
        population.validate([len(p) for p in pools], name="population")
        self.config = config
        self.pools = list(pools)
        self.population = population
        self.generator = generator
        self.generation = 0
        self.device = self.pools[0].device
        #: The run's :class:`Lineage` (uids and the phylogeny): the algorithm's when given, else the mainland's own
        #: (then checkpointed with the mainland).
        self._owns_lineage = lineage is None
        self.lineage = Lineage(self.device) if lineage is None else lineage
        self.uids = [self.lineage.new_uids(len(p)) for p in self.pools]
        for c, u in enumerate(self.uids):
            self.lineage.record(u, torch.full_like(u, -1), class_index=c, generation=0, origin="initial")
        self._asked = False
        #: The :class:`Generation` the last ``tell`` acted on (as it returned it); ``None`` before the first
        #: ``tell`` and after ``load_state_dict`` (not checkpointed).
        self.last: Generation | None = None
        #: The elite teams of the last ``tell`` (the first ``num_elites`` teams of the population), with ids into
        #: the current :attr:`pools`; ``None`` before the first ``tell``.
        self.elites: TeamBatch | None = None

    @classmethod
    def random(
        cls,
        config: MainlandConfig,
        actor: ActorConfig | torch.nn.Module,
        composition: Sequence[int] | torch.Tensor,
        *,
        num_classes: int = 3,
        shared_init: bool = False,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
        lineage: Lineage | None = None,
    ) -> Mainland:
        """A population of randomly initialised teams (Algorithm 2 lines 2 and 6).

        Args:
            config: mainland settings.
            actor: architecture of every policy: an :class:`ActorConfig` (the paper's MLP, :class:`PolicyPool`) or
                any ``nn.Module`` mapping ``(..., obs_dim)`` to ``(..., action_dim)`` (:class:`ModulePool`, its own
                ``reset_parameters`` init).
            composition: (team_size,) class of each slot shared by all teams, or (population_size, team_size).
            num_classes: number of classes (pools).
            shared_init: False: every slot of every team gets its own random policy. True: within a team, all
                slots of a class start with the same random policy (the paper does not say how the initial
                populations fill teams; sharing makes a class's agents move together, so random teams can meet
                the coupling by chance, see docs/mainland.md).
            device: device of the pools.
            generator: randomness for initial weights and for the mainland.
            lineage: the run's :class:`Lineage` (None: the mainland keeps its own).
        """
        classes = torch.as_tensor(composition, dtype=torch.long, device=device)
        if classes.dim() == 1:
            classes = classes.expand(config.population_size, -1).clone()
        if classes.shape[0] != config.population_size:
            raise ValueError(f"composition must have population_size={config.population_size} rows, got {classes.shape[0]}")
        if bool(((classes < 0) | (classes >= num_classes)).any()):
            raise ValueError(f"composition has class ids outside [0, {num_classes})")
        pools, ids = [], torch.empty_like(classes)
        flat_cls = classes.reshape(-1)
        P = classes.shape[0]
        for c in range(num_classes):
            slots = (flat_cls == c).nonzero().squeeze(1)
            if isinstance(actor, torch.nn.Module):  # any architecture (ModulePool); ActorConfig: the paper's MLP
                pool = ModulePool(actor, max(1, slots.numel()), device=device, generator=generator)
            else:
                pool = PolicyPool(actor, max(1, slots.numel()), device=device, generator=generator)
            if shared_init:
                teams_with_c = torch.unique(slots // classes.shape[1])
                new_ids = pool.init_random(teams_with_c.numel()) if teams_with_c.numel() else None
                if new_ids is not None:
                    per_team = torch.full((P,), -1, dtype=torch.long, device=device)
                    per_team[teams_with_c] = new_ids.to(device)
                    ids.view(-1)[slots] = per_team[slots // classes.shape[1]]
            elif slots.numel():
                ids.view(-1)[slots] = pool.init_random(slots.numel()).to(ids.device)
            if config.init_scale != 1.0 and len(pool):
                every = torch.arange(len(pool), device=pool.device)
                pool.set_flat(every, pool.get_flat(every) * config.init_scale)
            pools.append(pool)
        return cls(config, pools, TeamBatch(classes, ids), generator=generator, lineage=lineage)

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> TeamBatch:
        """The population to evaluate (Algorithm 3 line 3). Must be followed by :meth:`tell` (or :meth:`cancel`)."""
        if self._asked:
            raise RuntimeError("Mainland.ask() called twice without tell(): evaluate the asked teams and tell their "
                               "fitness, or cancel() the ask")
        self._asked = True
        return self.population

    def cancel(self) -> None:
        """Withdraw the pending :meth:`ask` (an evaluation that failed): nothing changes, the next ``ask`` gives
        the same population again."""
        if not self._asked:
            raise RuntimeError("Mainland.cancel() without a pending ask()")
        self._asked = False

    def tell(self, phi: torch.Tensor, tie_break: torch.Tensor | None = None) -> Generation:
        """Take the fitness of the asked teams and make the next generation (Algorithm 3 lines 4-11):
        :func:`rank_teams`, :func:`select_parents`, :func:`crossover`, :func:`mutation_units` and
        :func:`perturb`, then the pools rebuilt from the policies the next population uses.

        Args:
            phi: (population_size,) team fitness of the teams returned by :meth:`ask`, in that order.
            tie_break: optional (population_size,) or (population_size, k) secondary keys, most important
                first: teams with equal phi are ranked by them lexicographically (e.g. the number of ore
                transitions, then the dense-reward return). ``None`` ranks by phi alone, as Algorithm 3 line 4.

        Returns:
            The told :class:`Generation` (teams, their pools, phi, ranking, elites).
        """
        if not self._asked:
            raise RuntimeError("Mainland.tell() called without ask(): call ask() and evaluate those teams first")
        phi = torch.as_tensor(phi, device=self.device).float().reshape(-1)
        P, e = self.config.population_size, self.config.num_elites
        if phi.numel() != P:
            raise ValueError(f"tell: phi must have population_size={P} values, got {phi.numel()}")
        if not bool(torch.isfinite(phi).all()):
            raise ValueError("tell: phi contains NaN or inf")
        if tie_break is not None:
            tie_break = torch.as_tensor(tie_break, device=self.device).float()
            tie_break = tie_break.reshape(P, -1) if tie_break.numel() % P == 0 else tie_break
            if tie_break.dim() != 2 or tie_break.shape[0] != P or not bool(torch.isfinite(tie_break).all()):
                raise ValueError(f"tell: tie_break must be finite, of shape (population_size={P},) or ({P}, k)")
        self._asked = False
        g = self.generator
        pop, told_pools = self.population, self.pools
        order = rank_teams(phi, tie_break)  # line 4
        self.elites = pop[order[:e]]
        n_new = P - e
        created = 0
        if n_new > 0:
            t_x, t_y = select_parents(order, e, n_new, self.config.tournament_size, g)  # lines 6-7
            child_cls, child_ids = crossover(pop, t_x, t_y, self.config.crossover, len(self.pools), g)  # line 8
            created = self._mutate(torch.cat([self.elites.classes, child_cls]),
                                   torch.cat([self.elites.policy_ids, child_ids]))  # lines 9-11
        self.generation += 1
        self.last = Generation(pop, told_pools, phi, order, e, created, self.generation)
        return self.last

    def _mutate(self, next_cls: torch.Tensor, next_ids: torch.Tensor) -> int:
        """Lines 9 and 11: mutate the children's policies (rows e.. of the (P, S) next population), each mutated
        policy a new pool entry; each class's pool rebuilt from the policies the next population uses.

        Returns the number of policies created."""
        e, S = self.config.num_elites, next_cls.shape[1]
        is_child = torch.zeros_like(next_cls, dtype=torch.bool)
        is_child[e:] = True
        pools, uids, created = [], [], 0
        for c, pool in enumerate(self.pools):  # one pass per class (3), every slot of the class at once
            in_class = next_cls == c
            slots = (in_class & is_child).view(-1).nonzero().squeeze(1)  # children's class-c slots, row-major
            mutating, followers, leader = mutation_units(slots, next_ids, S, self.config, self.generator)
            fresh, class_uids, n_mut = self._breed(c, pool, next_ids, in_class, mutating, followers, leader)
            pools.append(fresh)
            uids.append(class_uids)
            created += n_mut
        self.pools, self.uids = pools, uids
        self.population = TeamBatch(next_cls, next_ids)
        self.elites = self.population[:e]  # ids into the new pools (the elites lead the next population)
        return created

    def _breed(
        self,
        c: int,
        pool: PolicyPool,
        ids: torch.Tensor,
        in_class: torch.Tensor,
        mutating: torch.Tensor,
        followers: torch.Tensor | None = None,
        leader: torch.Tensor | None = None,
    ) -> tuple[PolicyPool, torch.Tensor, int]:
        """Class ``c``'s next pool: the policies its unmutated slots use, then one mutated copy per slot of
        ``mutating`` (Algorithm 3 line 9), perturbed in place in the new pool's storage.

        Args:
            c: class id; ``pool`` its current pool.
            ids: (P, S) next population's policy ids into the current pools, rewritten in place to ids into
                the new pool for the slots of ``in_class`` (P, S) bool.
            mutating: (n,) flat slot indices (row-major, ascending) whose policies are mutated.
            followers, leader: optional (f,) flat slot indices that take the child of ``mutating[leader]``
                (``mutation_unit="team_policy"``), or keep its parent when that mutation is dropped.

        Returns:
            The new pool, its (len,) uids, and the number of policies created. A mutation that stays non-finite
            after ``max_redraws`` is dropped: its slot keeps the parent.
        """
        flat_ids = ids.view(-1)
        keep_mask = in_class.clone().view(-1)
        keep_mask[mutating] = False
        if followers is not None:
            keep_mask[followers] = False
        parents = flat_ids[mutating]
        keep = torch.unique(flat_ids[keep_mask])  # sorted
        fresh = pool.derive(keep, parents)  # kept entries, then a copy of each mutated slot's parent
        _, ok = perturb(fresh.flat[keep.numel() :], self.config, self.generator, inplace=True)
        if not bool(ok.all()):  # rare: the failed slots keep their parents, the failed copies are dropped
            keep_mask[mutating[~ok]] = True
            if followers is not None:
                failed = ~ok[leader]
                keep_mask[followers[failed]] = True
                followers, leader = followers[~failed], torch.cumsum(ok, 0)[leader[~failed]] - 1
            children = fresh.flat[keep.numel() :][ok]
            mutating, parents = mutating[ok], parents[ok]
            keep = torch.unique(flat_ids[keep_mask])
            fresh = pool.derive(keep, parents)
            fresh.flat[keep.numel() :] = children
        n = mutating.numel()
        child_uids = self.lineage.new_uids(n)
        self.lineage.record(child_uids, self.uids[c][parents], class_index=c, generation=self.generation + 1, origin="mutation")
        kept = keep_mask.nonzero().squeeze(1)
        flat_ids[kept] = torch.searchsorted(keep, flat_ids[kept])
        flat_ids[mutating] = keep.numel() + torch.arange(n, device=self.device)
        if followers is not None:
            flat_ids[followers] = flat_ids[mutating[leader]]
        return fresh, torch.cat([self.uids[c][keep], child_uids]), n

    def _compact(self, classes: torch.Tensor, ids: torch.Tensor, new: list) -> None:
        """Rebuild each class's pool from the policies the next population uses, plus new entries.

        Args:
            classes, ids: (P, S) next population; ids >= 0 index the current pools, ids = -1 - k the k-th new
                entry of that slot's class.
            new: per class ``None`` or ``(flat (m, P), uids (m,))``.
        """
        pools, uids = [], []
        for c, pool in enumerate(self.pools):
            in_class = classes == c
            keep = torch.unique(ids[in_class & (ids >= 0)])  # sorted
            remap = torch.full((len(pool),), -1, dtype=torch.long, device=self.device)
            remap[keep] = torch.arange(keep.numel(), device=self.device)
            extra = 0 if new[c] is None else new[c][0].shape[0]
            fresh = pool.subset(keep, capacity=keep.numel() + extra)  # pool-local parents only survive where kept
            class_uids = self.uids[c][keep]
            if new[c] is not None:
                flat_new, uid_new = new[c]
                fresh.add(flat_new)
                class_uids = torch.cat([class_uids, uid_new.to(self.device)])
            ids = ids.clone()
            sel = in_class & (ids >= 0)
            ids[sel] = remap[ids[sel]]  # masked: a class may have no entries (remap of size 0)
            sel_new = in_class & (ids < 0)
            ids[sel_new] = keep.numel() + (-1 - ids[sel_new])
            pools.append(fresh)
            uids.append(class_uids)
        self.pools = pools
        self.uids = uids
        self.population = TeamBatch(classes, ids)

    def replace_non_elites(self, classes: torch.Tensor, policies: list) -> None:
        """Replace every team after the elites by new teams (Algorithm 2 lines 14-15: T <- T[0:e] u T').

        Args:
            classes: (P - e, S) compositions of the new teams.
            policies: per class ``None`` or ``(flat (m, P), uids (m,))``: the policies of that class's slots in
                row-major slot order (e.g. drawn from the elite archives). Repeated uids share one pool entry.
        """
        e = self.config.num_elites
        P = self.config.population_size
        classes = classes.to(self.device).long()
        if classes.shape != (P - e, self.population.team_size):
            raise ValueError(f"classes must have shape ({P - e}, {self.population.team_size}), got {tuple(classes.shape)}")
        if self._asked:
            raise RuntimeError("replace_non_elites() between ask() and tell(): tell the asked teams first")
        self._replace_rows(e, classes, policies, "replace_non_elites")

    def migrate(self, classes: torch.Tensor, policies: list) -> None:
        """Replace the last ``k`` teams of the next population by migrants (MERL's learners' team each generation).

        Args:
            classes: (k, S) compositions of the migrant teams, ``1 <= k <= population_size - num_elites``.
            policies: as :meth:`replace_non_elites`, for these ``k`` teams.
        """
        e, P = self.config.num_elites, self.config.population_size
        classes = classes.to(self.device).long()
        k = classes.shape[0] if classes.dim() == 2 else -1
        if classes.dim() != 2 or classes.shape[1] != self.population.team_size or not 1 <= k <= P - e:
            raise ValueError(f"migrate: classes must have shape (k, {self.population.team_size}) with 1 <= k <= "
                             f"population_size - num_elites = {P - e}, got {tuple(classes.shape)}")
        if self._asked:
            raise RuntimeError("migrate() between ask() and tell(): tell the asked teams first")
        self._replace_rows(P - k, classes, policies, "migrate")

    def migrate_team(self, composition: torch.Tensor, flats: Sequence[torch.Tensor], *, origin: str = "learner") -> None:
        """One migrant team (a team of learners: every class-c slot plays ``flats[c]``) replaces the next
        population's last team; each class's migrant gets a new uid in the lineage (``origin``, no parent).

        Args:
            composition: (S,) class of each slot.
            flats: one (P,) policy per class (a class without slots is skipped).
        """
        classes = composition.to(self.device).long().reshape(1, -1)
        policies = []
        for c, flat in enumerate(flats):
            k = int((classes == c).sum())
            if k == 0:
                policies.append(None)
                continue
            uid = self.lineage.new_uids(1)
            self.lineage.record(uid, torch.full_like(uid, -1), class_index=c, generation=self.generation, origin=origin)
            policies.append((flat.to(self.device).unsqueeze(0).expand(k, -1), uid.expand(k)))
        self.migrate(classes, policies)

    def _replace_rows(self, start: int, classes: torch.Tensor, policies: list, caller: str) -> None:
        """Teams ``start..P-1`` of the population become ``classes`` played by ``policies``; the pools are
        rebuilt from what the population then uses."""
        e = self.config.num_elites
        ids = torch.zeros_like(classes)
        new = []
        for c in range(len(self.pools)):
            mask = classes == c
            if policies[c] is None or not bool(mask.any()):
                if bool(mask.any()):
                    raise ValueError(f"{caller}: class {c} has slots but no policies")
                new.append(None)
                continue
            flat, uid = policies[c]
            if flat.shape[0] != int(mask.sum()):
                raise ValueError(f"{caller}: class {c} has {int(mask.sum())} slots but {flat.shape[0]} policies")
            unique, inverse = torch.unique(uid.to(self.device), return_inverse=True)
            first = torch.full((unique.numel(),), -1, dtype=torch.long, device=self.device)
            first.scatter_reduce_(0, inverse, torch.arange(inverse.numel(), device=self.device), "amin", include_self=False)
            ids[mask] = -1 - inverse
            new.append((flat.to(self.device)[first], unique))
        self._compact(
            torch.cat([self.population.classes[:start], classes]), torch.cat([self.population.policy_ids[:start], ids]), new
        )
        if self.elites is not None:
            self.elites = self.population[:e]  # compaction renumbers the elites' policies too

    def team_uids(self, teams: TeamBatch) -> torch.Tensor:
        """(num_teams, team_size) uid of the policy in every slot of ``teams`` (ids into the current pools)."""
        out = torch.empty_like(teams.policy_ids)
        for c, u in enumerate(self.uids):
            mask = teams.classes == c
            out[mask] = u[teams.policy_ids[mask]]
        return out

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict:
        return {
            "config": asdict(self.config),
            "pools": [p.state_dict() for p in self.pools],
            "uids": [u.clone() for u in self.uids],
            "classes": self.population.classes.clone(),
            "policy_ids": self.population.policy_ids.clone(),
            "generation": self.generation,
            "lineage": self.lineage.state_dict() if self._owns_lineage else None,
            "asked": self._asked,
            "generator": None if self.generator is None else self.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        pools = []
        for p, s in zip(self.pools, state["pools"], strict=True):
            fresh = p.empty(1)
            fresh.load_state_dict(s)
            pools.append(fresh)
        self.pools = pools
        self.uids = [u.to(self.device) for u in state["uids"]]
        self.population = TeamBatch(state["classes"].to(self.device), state["policy_ids"].to(self.device))
        self.generation = state["generation"]
        if self._owns_lineage:
            self.lineage.load_state_dict(state["lineage"])
        self._asked = state["asked"]
        # elites is derived state: the population's first num_elites teams once a generation has been told
        self.elites = self.population[: self.config.num_elites] if self.generation > 0 else None
        if self.generator is not None and state["generator"] is not None:
            self.generator.set_state(state["generator"])
