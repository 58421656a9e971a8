"""The ceiling of the policy class: distil the scripted ``HeuristicTeam`` into the paper's actor (issue 11).

    python experiments/distill_heuristic.py                                    # CM c=3 and CIM c=3, both radii
    python experiments/distill_heuristic.py --problems common_interest_mining --couplings 6
    python experiments/distill_heuristic.py --save runs/distilled               # keep the actors (flat vectors)
    python experiments/distill_heuristic.py --probe runs/daim_cim/seed0         # distil on the run's map, probe it
    python experiments/distill_heuristic.py --probe runs/daim_cim/seed0 --load runs/distilled/<file>.pt

One actor per class (the paper's actor: 3 hidden ReLU layers, tanh outputs, :class:`ActorConfig`), reading only
``("agents", "observation")`` (16 values in CM, 24 in CIM) and writing ``(dx, dy, fire)`` in [-1, 1], is trained
to copy the heuristic, which reads the full state. DAgger (Ross et al., 2011): round 0 rolls out the heuristic
team; every later round rolls out the current students (each team's step taken by the heuristic with probability
``beta ** round``, 0 by default) and labels every visited state with the heuristic's action; the labelled states
of all rounds are aggregated and each class's actor is trained on its own agents' states by regression: MSE on
(dx, dy) after the tanh, and on fire a logistic loss on the sign (binary cross-entropy of
``p = (1 + a_fire) / 2`` against ``fire > 0``, computed on the pre-tanh output). The heuristic always fires.

The distilled team's phi (mean and best over ``--eval-teams`` episodes on the default map, the heuristic's own phi
and that of random actor teams, all on the same spawns) measures how much of the scripted behaviour the actor can
represent from its partial observation: the ceiling of the policy class on that map. ``--radius`` chooses the
observation radius: ``default`` (drawn in [8, 12] per agent, the env's default), ``unlimited`` (a reset override of
``("agents", "observation_radius")`` to 1e3, larger than the world's diagonal) or both. The heuristic ignores the
radius (it reads the state), so only the students' inputs change.

``--probe RUN_DIR`` uses the distilled actors as probes of a DA-IM checkpoint: per class, the distance in the
island's learned behavior space (``island.behavior``) between the distilled policy and the mainland elites'
policies, each played in the same slot of the same elite team (see :func:`probe_run`). The distilled policies are
measuring sticks only; they never seed a learning run.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.behavior import EPISODE_KEYS
from daim_torchrl.envs import MiningConfig, MiningEnv
from daim_torchrl.envs.config import NUM_CLASSES
from daim_torchrl.envs.heuristics import HeuristicTeam
from daim_torchrl.metrics import mean_pairwise_distance
from daim_torchrl.policies import (
    ActorConfig,
    PolicyPool,
    flat_to_params,
    gather_slots,
    layer_keys,
    params_template,
    params_to_flat,
)
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch

#: Observation radius of the "unlimited" setting: beyond the 100 x 100 world's diagonal (141), so every agent and
#: every sensed ore is in view. A reset override; the env's default range is not changed.
UNLIMITED_RADIUS = 1e3
RADII = ("default", "unlimited")


@dataclass(frozen=True)
class DistillConfig:
    """DAgger schedule and regression settings. Defaults are the issue's recipe (8 rounds of 256 teams x 50 steps).

    Attributes:
        rounds: DAgger rounds; round 0 rolls out the heuristic, rounds >= 1 the current students.
        teams: teams (env rows) rolled out per round; each runs one episode of ``max_steps``.
        beta: the heuristic acts for a whole team step with probability ``beta ** round`` in rounds >= 1
            (DAgger's mixture policy); 0 (default): pure students after round 0.
        updates: Adam steps per round, on minibatches drawn from all the labelled states aggregated so far.
            1000 x 8 rounds train the three actors in about a minute on an idle core (CM c=3, seed 0: phi
            0.82 at 600, 0.88 at 2000; the loss on the students' states plateaus near 0.2 either way).
        batch_size: states per class per Adam step.
        lr: Adam step size (decayed by a cosine over each round's updates down to ``lr / 10``).
        fire_weight: weight of the fire loss against the (dx, dy) MSE.
        hidden_dim: the actor's hidden width (:class:`ActorConfig`; 64 is the package's default). A probe needs
            the run's ``hidden_dim``.
        obs_radius: ``"default"`` (the env's draw) or ``"unlimited"`` (:data:`UNLIMITED_RADIUS`).
        seed: seeds the actors' initial weights and the minibatch / mixing draws.
    """

    rounds: int = 8
    teams: int = 256
    beta: float = 0.0
    updates: int = 1000
    batch_size: int = 1024
    lr: float = 3e-3
    fire_weight: float = 0.1
    hidden_dim: int = 64
    obs_radius: str = "default"
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("rounds", "teams", "updates", "batch_size", "hidden_dim"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"DistillConfig.{name} must be an integer >= 1, got {value!r}")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"DistillConfig.beta must lie in [0, 1], got {self.beta!r}")
        if not self.lr > 0 or not self.fire_weight >= 0:
            raise ValueError(f"DistillConfig.lr must be > 0 and fire_weight >= 0, got {self.lr}, {self.fire_weight}")
        if self.obs_radius not in RADII:
            raise ValueError(f"DistillConfig.obs_radius must be one of {RADII}, got {self.obs_radius!r}")


# ---------------------------------------------------------------------------------------------------- rollouts
def _reset_overrides(env: MiningEnv, obs_radius: str) -> TensorDict | None:
    """Reset overrides for ``obs_radius``: ``None`` for the env's default draw."""
    if obs_radius == "default":
        return None
    B, S = env.num_envs, env.team_size
    radius = torch.full((B, S), UNLIMITED_RADIUS, device=env.device)
    agents = TensorDict({keys.OBSERVATION_RADIUS[1]: radius}, batch_size=[B, S])
    return TensorDict({keys.AGENTS: agents}, batch_size=[B]).to(env.device)


def _state_td(env: MiningEnv) -> TensorDict:
    """The env's current state under the keys :meth:`HeuristicTeam.actions` reads, batch ``[B]``."""
    st = env.state
    B, S, K = env.num_envs, env.team_size, env.num_ores
    agents = TensorDict({keys.AGENT_POSITION[1]: st["position"], keys.AGENT_CLASS[1]: st["class"]}, batch_size=[B, S])
    ores = TensorDict(
        {
            keys.ORE_POSITION[1]: st["ore_position"],
            keys.ORE_KIND[1]: st["ore_kind"],
            keys.ORE_STAGE[1]: st["ore_stage"],
            keys.ORE_VALUE[1]: st["ore_value"],
        },
        batch_size=[B, K],
    )
    return TensorDict({keys.AGENTS: agents, keys.ORES: ores}, batch_size=[B], device=env.device)


def class_pools(actor: ActorConfig, flat: torch.Tensor) -> list[PolicyPool]:
    """One pool per class holding that class's policy: ``flat`` (3, P) or (3, n, P) for n policies per class."""
    flat = flat if flat.dim() == 3 else flat.unsqueeze(1)
    pools = []
    for c in range(NUM_CLASSES):
        pool = PolicyPool(actor, flat.shape[1], device=flat.device)
        pool.add(flat[c])
        pools.append(pool)
    return pools


@torch.no_grad()
def rollout(
    env: MiningEnv,
    heuristic: HeuristicTeam,
    pools: list[PolicyPool] | None,
    *,
    obs_radius: str = "default",
    beta: float = 0.0,
    per_team_policy: bool = False,
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """One episode in every row of ``env``, labelled by the heuristic at every visited state.

    Args:
        env: the batched env (B rows, default classes).
        heuristic: the labeller (and the acting team when ``pools`` is None).
        pools: one pool per class (:func:`class_pools`), or None to roll out the heuristic itself.
        obs_radius: ``"default"`` or ``"unlimited"``.
        beta: probability that the heuristic takes a team's step instead of the students.
        per_team_policy: row b plays policy b of each pool (random actor teams); else policy 0.
        generator: draws of the beta mixture.

    Returns:
        ``phi`` (B,), and per visited state (rows before their first done): ``observation`` (N, S, obs_dim),
        ``label`` (N, S, 3) the heuristic's actions, ``classes`` (N, S).
    """
    B, S, T = env.num_envs, env.team_size, env.config.max_steps
    td = env.reset(_reset_overrides(env, obs_radius))
    classes = td.get(keys.AGENT_CLASS)
    policies = None
    if pools is not None:
        ids = torch.arange(B, device=env.device) if per_team_policy else torch.zeros(B, dtype=torch.long, device=env.device)
        policies = gather_slots(pools, classes, ids.unsqueeze(1).expand(B, S))
    obs = td.get(keys.OBSERVATION)
    alive = torch.ones(B, dtype=torch.bool, device=env.device)
    phi = torch.zeros(B, device=env.device)
    seen_obs, seen_label, seen_cls = [], [], []
    for _ in range(T):
        label = heuristic.actions(_state_td(env))
        action = label
        if policies is not None:
            action = policies(obs)
            if beta > 0:
                expert = torch.rand(B, 1, 1, device=env.device, generator=generator) < beta
                action = torch.where(expert, label, action)
        seen_obs.append(obs[alive])
        seen_label.append(label[alive])
        seen_cls.append(classes[alive])
        nxt = env.step_tensors(action.contiguous())
        phi = torch.where(alive, nxt.fitness, phi)
        alive = alive & ~(nxt.terminated | nxt.truncated).squeeze(-1)
        obs = nxt.observation
        if not bool(alive.any()):
            break
    return {
        "phi": phi,
        "observation": torch.cat(seen_obs),
        "label": torch.cat(seen_label),
        "classes": torch.cat(seen_cls),
    }


# ---------------------------------------------------------------------------------------------------- regression
class Students:
    """The three class actors as stacked parameters (3, ...), trained together in one batched forward.

    The parameters live in the layout of :func:`params_template` (batch (3,)), so :meth:`flat` is the package's
    flat-vector conversion and :func:`class_pools` plays them with the same vectorized forward as the mainland.
    """

    def __init__(self, actor: ActorConfig, generator: torch.Generator) -> None:
        self.actor = actor
        init = PolicyPool(actor, NUM_CLASSES, generator=generator)
        init.init_random(NUM_CLASSES)
        params = init.get_params(torch.arange(NUM_CLASSES))
        self._template = params_template(actor)
        self.weights = [params.get(wk).clone().requires_grad_() for wk, _ in layer_keys(actor)]
        self.biases = [params.get(bk).clone().requires_grad_() for _, bk in layer_keys(actor)]

    def parameters(self) -> list[torch.Tensor]:
        return [*self.weights, *self.biases]

    def preactivation(self, obs: torch.Tensor) -> torch.Tensor:
        """Pre-tanh outputs (3, n, 3) of each class's actor on its own observations ``obs`` (3, n, obs_dim)."""
        x = obs
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
            if i < last:
                x = torch.relu(x)
        return x

    def flat(self) -> torch.Tensor:
        """(3, P) flat vectors, row c the actor of class c."""
        params = self._template.expand(NUM_CLASSES).clone()
        for (wk, bk), w, b in zip(layer_keys(self.actor), self.weights, self.biases, strict=True):
            params.set(wk, w.detach().clone())
            params.set(bk, b.detach().clone())
        return params_to_flat(params)

    def load_flat(self, flat: torch.Tensor) -> None:
        params = flat_to_params(flat, self._template)
        with torch.no_grad():
            for (wk, bk), w, b in zip(layer_keys(self.actor), self.weights, self.biases, strict=True):
                w.copy_(params.get(wk))
                b.copy_(params.get(bk))


def imitation_loss(
    z: torch.Tensor, label: torch.Tensor, fire_weight: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Imitation loss of pre-tanh outputs ``z`` (..., 3) against heuristic actions ``label`` (..., 3).

    Returns:
        (total, move MSE on tanh(z)[..., :2], fire logistic loss), each a scalar mean. The fire term is the
        binary cross-entropy of ``(1 + tanh z) / 2`` against ``label_fire > 0``: ``softplus(-2 y z)``, y = +-1.
    """
    move = (torch.tanh(z[..., :2]) - label[..., :2]).pow(2).mean()
    sign = torch.where(label[..., 2] > 0, 1.0, -1.0)
    fire = F.softplus(-2.0 * sign * z[..., 2]).mean()
    return move + fire_weight * fire, move, fire


def _per_class(data: list[dict[str, torch.Tensor]]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Aggregated (observation (N_c, obs_dim), label (N_c, 3)) of every class over the rounds' datasets."""
    obs = torch.cat([d["observation"] for d in data]).flatten(0, 1)
    label = torch.cat([d["label"] for d in data]).flatten(0, 1)
    cls = torch.cat([d["classes"] for d in data]).flatten()
    return [(obs[cls == c], label[cls == c]) for c in range(NUM_CLASSES)]


@torch.no_grad()
def dataset_loss(students: Students, data: dict[str, torch.Tensor], fire_weight: float) -> dict[str, float]:
    """Imitation loss, move MSE and fire-sign accuracy of the students on one round's labelled states."""
    totals = {"loss": 0.0, "move_mse": 0.0, "fire_acc": 0.0}
    per_class = _per_class([data])
    n = min(x.shape[0] for x, _ in per_class)
    obs = torch.stack([x[:n] for x, _ in per_class])
    label = torch.stack([y[:n] for _, y in per_class])
    z = students.preactivation(obs)
    loss, move, _ = imitation_loss(z, label, fire_weight)
    totals["loss"], totals["move_mse"] = float(loss), float(move)
    totals["fire_acc"] = float(((z[..., 2] > 0) == (label[..., 2] > 0)).float().mean())
    return totals


def train(students: Students, data: list[dict[str, torch.Tensor]], cfg: DistillConfig, generator: torch.Generator) -> float:
    """``cfg.updates`` Adam steps on the aggregated dataset; returns the mean loss of the last tenth."""
    per_class = _per_class(data)
    optimizer = torch.optim.Adam(students.parameters(), lr=cfg.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, cfg.updates, eta_min=cfg.lr / 10)
    tail = []
    for step in range(cfg.updates):
        picks = [torch.randint(x.shape[0], (cfg.batch_size,), generator=generator) for x, _ in per_class]
        obs = torch.stack([x[i] for (x, _), i in zip(per_class, picks, strict=True)])
        label = torch.stack([y[i] for (_, y), i in zip(per_class, picks, strict=True)])
        loss, _, _ = imitation_loss(students.preactivation(obs), label, cfg.fire_weight)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        if step >= cfg.updates - max(1, cfg.updates // 10):
            tail.append(float(loss.detach()))
    return sum(tail) / len(tail)


def distill(env: MiningEnv, cfg: DistillConfig, *, log=print) -> tuple[torch.Tensor, list[dict[str, float]]]:
    """DAgger distillation of ``HeuristicTeam`` into one actor per class on ``env``'s map.

    Args:
        env: the env to roll out in; its ``num_envs`` must be ``cfg.teams``.
        cfg: schedule.
        log: called with one line per round (``None`` to stay quiet).

    Returns:
        (3, P) flat vectors (row c: class c's actor) and per round ``{"round", "phi", "loss_before",
        "move_mse_before", "fire_acc_before", "loss_after", "train_loss", "states"}``: the phi of the teams rolled
        out, the imitation loss of the students *before* training on that round's states (round 0: the untrained
        actors on the heuristic's states) and after.
    """
    if env.num_envs != cfg.teams:
        raise ValueError(f"env has {env.num_envs} rows but DistillConfig.teams is {cfg.teams}")
    actor = ActorConfig(obs_dim=env.config.obs_dim, hidden_dim=cfg.hidden_dim)
    generator = torch.Generator().manual_seed(cfg.seed)
    heuristic = HeuristicTeam(env.config)
    students = Students(actor, generator)
    data, history = [], []
    for r in range(cfg.rounds):
        clock = time.perf_counter()
        pools = None if r == 0 else class_pools(actor, students.flat())
        beta = 1.0 if r == 0 else cfg.beta**r
        batch = rollout(env, heuristic, pools, obs_radius=cfg.obs_radius, beta=beta, generator=generator)
        before = dataset_loss(students, batch, cfg.fire_weight)
        data.append(batch)
        train_loss = train(students, data, cfg, generator)
        after = dataset_loss(students, batch, cfg.fire_weight)
        row = {
            "round": r,
            "phi": float(batch["phi"].mean()),
            "loss_before": before["loss"],
            "move_mse_before": before["move_mse"],
            "fire_acc_before": before["fire_acc"],
            "loss_after": after["loss"],
            "train_loss": train_loss,
            "states": int(batch["observation"].shape[0]),
        }
        history.append(row)
        if log is not None:
            log(
                f"  round {r}: rollout phi {row['phi']:.3f} ({'heuristic' if r == 0 else 'students'}), "
                f"imitation loss on its states {row['loss_before']:.4f} -> {row['loss_after']:.4f} "
                f"(move MSE {row['move_mse_before']:.4f}, fire sign {row['fire_acc_before']:.1%}), "
                f"{row['states']} team states, {time.perf_counter() - clock:.1f} s"
            )
    return students.flat(), history


@torch.no_grad()
def evaluate(env: MiningEnv, actor: ActorConfig, flat: torch.Tensor, *, obs_radius: str, seed: int = 1) -> dict[str, torch.Tensor]:
    """phi (B,) of the distilled team, the heuristic and random actor teams, on the same spawns (and radii).

    The env's generator state is saved and restored before each of the three rollouts, so all three see the same
    episodes; random actor teams have one freshly initialised policy per class and team (seeded by ``seed``).
    """
    heuristic = HeuristicTeam(env.config)
    state = env.get_rng_state()
    out = {}
    env.set_rng_state(state)
    out["distilled"] = rollout(env, heuristic, class_pools(actor, flat), obs_radius=obs_radius)["phi"]
    env.set_rng_state(state)
    out["heuristic"] = rollout(env, heuristic, None, obs_radius=obs_radius)["phi"]
    g = torch.Generator().manual_seed(seed)
    random_pools = []
    for _ in range(NUM_CLASSES):
        pool = PolicyPool(actor, env.num_envs, generator=g)
        pool.init_random(env.num_envs)
        random_pools.append(pool)
    env.set_rng_state(state)
    out["random"] = rollout(env, heuristic, random_pools, obs_radius=obs_radius, per_team_policy=True)["phi"]
    return out


# ---------------------------------------------------------------------------------------------------- probe
def _slot_pairs(teams: TeamBatch, cls: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(team, slot) indices (m,), (m,) of every slot of class ``cls`` in ``teams``."""
    team, slot = (teams.classes == cls).nonzero(as_tuple=True)
    return team, slot


@torch.no_grad()
def _slot_descriptors(
    env: MiningEnv, pools: list, teams: TeamBatch, cls: int, candidates: torch.Tensor | None, episodes: int, behavior
) -> tuple[torch.Tensor, torch.Tensor]:
    """Descriptors of every class-``cls`` slot of ``teams``, played by its own policy or by each candidate.

    Args:
        candidates: ``None`` (every slot keeps its team's policy) or (k, P): candidate j replaces the policy of
            one class-``cls`` slot at a time, the rest of the team unchanged.

    Returns:
        descriptors (k, m, E, latent) for the m (team, slot) pairs of :func:`_slot_pairs` (k = 1 for ``None``) and
        the teams' phi (k, m, E).
    """
    team, slot = _slot_pairs(teams, cls)
    m = team.numel()
    base = teams[team]  # one row per pair
    local = list(pools)
    if candidates is None:
        k, played = 1, base
    else:
        k = candidates.shape[0]
        pool = pools[cls].subset(torch.arange(len(pools[cls])), capacity=len(pools[cls]) + k)
        first = len(pool)
        pool.add(candidates)
        local[cls] = pool
        ids = base.policy_ids.repeat(k, 1)
        rows = torch.arange(k * m)
        ids[rows, slot.repeat(k)] = first + torch.arange(k).repeat_interleave(m)
        played = TeamBatch(base.classes.repeat(k, 1), ids)
    result = evaluate_teams(env, local, played, episodes_per_team=episodes)
    traj = result[keys.TRAJECTORIES]  # (k * m, E, S, T)
    own = traj.transpose(1, 2)[torch.arange(k * m), slot.repeat(k)]  # (k * m, E, T)
    codes = behavior.encode(own.select(*EPISODE_KEYS))
    return codes.reshape(k, m, episodes, -1), result["phi_episodes"].reshape(k, m, episodes)


def run_env(algo, num_envs: int) -> MiningEnv:
    """An env on the run's mainland map (its layout and generator state), with ``num_envs`` rows."""
    env = MiningEnv(algo.env.config, num_envs=num_envs, seed=0)
    env.set_rng_state(algo.env.get_rng_state())
    return env


@torch.no_grad()
def probe_run(algo, flat: torch.Tensor, *, episodes: int = 4, max_products: int = 16) -> list[dict[str, float]]:
    """How far the mainland's elite policies lie from the distilled policy in each island's behavior space.

    For class c: every class-c slot of every mainland elite team (the population's first ``num_elites`` teams) is
    played by its own policy and, in the same team, by the distilled class-c actor, by the island's current DDPG
    actor (theta^pg) and by the island products (theta^pg / theta^n) held in its elite archive A^E (the newest
    ``max_products``); ``episodes`` episodes each on the mainland's map. Descriptors are ``island.behavior``'s
    codes of the slot's episode, averaged over the episodes. Distances are per (team, slot) pair, so teammates
    and map are the same on both sides; spawns and radii are drawn afresh per episode, which ``noise`` measures.

    Returns:
        per class: ``pairs``; ``noise`` (median distance between the two halves of an elite policy's own
        episodes: the resolution of the measurement); ``elite_to_distilled`` (median paired distance);
        ``nearest_elite`` (distance from the distilled policy's mean descriptor to the nearest elite policy's);
        ``archive_spread`` (A^E's mean pairwise distance); ``pg_to_distilled``; ``product_to_distilled`` (the
        smallest median paired distance over the archived products, NaN if none); phi of the elite teams and
        with the distilled policy in the slot.
    """
    pop = algo.mainland.population
    e = algo.config.mainland.num_elites
    elites = pop[torch.arange(min(e, pop.num_teams))]
    pools = algo.mainland.pools
    rows = []
    for island in algo.islands:
        c = island.class_index
        pairs = int((elites.classes == c).sum())
        if pairs == 0 or not island.behavior.fitted:
            rows.append({"class": c, "pairs": pairs})
            continue
        env = run_env(algo, min(1024, pairs * episodes * (3 + max_products)))
        own, own_phi = _slot_descriptors(env, pools, elites, c, None, episodes, island.behavior)
        own = own[0]  # (m, E, L)
        half = episodes // 2
        noise = float((own[:, :half].mean(1) - own[:, half:].mean(1)).norm(dim=-1).median()) if half else float("nan")
        archive = island.elite
        own_products = island.lineage["uid"][(island.lineage["cls"] == c) & torch.isin(
            island.lineage["uid"], island.lineage.uids_of("island_pg", "island_es"))]
        is_product = torch.isin(archive.uids, own_products)
        products = archive.flat[is_product][-max_products:]
        candidates = torch.cat([flat[c : c + 1], island.learner.actor_flat().unsqueeze(0), products])
        codes, phi = _slot_descriptors(env, pools, elites, c, candidates, episodes, island.behavior)
        mean = codes.mean(2)  # (k, m, L)
        paired = (mean - own.mean(1)).norm(dim=-1)  # (k, m)
        distilled_mean = mean[0].mean(0)
        nearest = float((own.mean(1) - distilled_mean).norm(dim=-1).min())
        to_distilled = (mean[1:] - mean[0]).norm(dim=-1).median(1).values  # (k - 1,)
        rows.append(
            {
                "class": c,
                "pairs": pairs,
                "noise": noise,
                "elite_to_distilled": float(paired[0].median()),
                "nearest_elite": nearest,
                "archive_spread": mean_pairwise_distance(archive.descriptors),
                "pg_to_distilled": float(to_distilled[0]),
                "products": int(products.shape[0]),
                "product_to_distilled": float(to_distilled[1:].min()) if products.shape[0] else float("nan"),
                "phi_elites": float(own_phi.mean()),
                "phi_distilled_in_slot": float(phi[0].mean()),
            }
        )
    return rows


# ---------------------------------------------------------------------------------------------------- CLI
def _save(path: Path, flat: torch.Tensor, actor: ActorConfig, mining: MiningConfig, cfg: DistillConfig, phi: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "flat": flat.clone(),
            "actor": asdict(actor),
            "problem": mining.problem,
            "coupling": mining.coupling,
            "distill": asdict(cfg),
            "phi_mean": float(phi["distilled"].mean()),
        },
        path,
    )


def _load(path: Path) -> tuple[torch.Tensor, ActorConfig, dict]:
    saved = torch.load(path, map_location="cpu", weights_only=False)
    return saved["flat"], ActorConfig(**saved["actor"]), saved


def _probe_main(args, cfg: DistillConfig) -> None:
    clock = time.perf_counter()
    from daim_torchrl.algorithms import load_run

    algo = load_run(args.probe)
    print(f"# probe {args.probe}: {algo.frames:,} frames, iteration {algo.iteration} (loaded in {time.perf_counter() - clock:.0f} s)")
    mining = algo.env.config
    actor = ActorConfig(obs_dim=mining.obs_dim, hidden_dim=algo.config.hidden_dim)
    if args.load is not None:
        flat, saved_actor, saved = _load(args.load)
        if saved_actor != actor or saved["problem"] != mining.problem or saved["coupling"] != mining.coupling:
            raise SystemExit(
                f"error: {args.load} holds {saved['problem']} c={saved['coupling']} actors {saved_actor}, "
                f"the run is {mining.problem} c={mining.coupling} with {actor}"
            )
        print(f"distilled actors from {args.load} (phi {saved['phi_mean']:.3f} when saved)")
    else:
        cfg = DistillConfig(**{**asdict(cfg), "hidden_dim": algo.config.hidden_dim, "obs_radius": "default"})
        print(f"distilling on the run's map ({mining.problem} c={mining.coupling}) ...")
        flat, _ = distill(run_env(algo, cfg.teams), cfg)
        phi = evaluate(run_env(algo, args.eval_teams), actor, flat, obs_radius="default")
        print(f"distilled team phi {phi['distilled'].mean():.3f} (heuristic {phi['heuristic'].mean():.3f})")
        if args.save is not None:
            _save(args.save / f"{mining.problem}-c{mining.coupling}-probe.pt", flat, actor, mining, cfg, phi)
    rows = probe_run(algo, flat, episodes=args.probe_episodes)
    names = mining.class_names
    print(
        "\n| class | pairs | noise | elite-distilled | nearest elite | A^E spread | theta^pg-distilled | "
        "nearest product | phi elites | phi distilled in slot |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "noise" not in r:
            print(f"| {names[r['class']]} | {r['pairs']} | (no elite slot or behavior space not fitted) |")
            continue
        print(
            f"| {names[r['class']]} | {r['pairs']} | {r['noise']:.3f} | {r['elite_to_distilled']:.3f} | "
            f"{r['nearest_elite']:.3f} | {r['archive_spread']:.3f} | {r['pg_to_distilled']:.3f} | "
            f"{r['product_to_distilled']:.3f} ({r['products']}) | {r['phi_elites']:.3f} | {r['phi_distilled_in_slot']:.3f} |"
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", nargs="+", default=["cooperative_mining", "common_interest_mining"])
    parser.add_argument("--couplings", nargs="+", type=int, default=[3])
    parser.add_argument("--radius", choices=[*RADII, "both"], default="both")
    parser.add_argument("--rounds", type=int, default=DistillConfig.rounds)
    parser.add_argument("--teams", type=int, default=DistillConfig.teams)
    parser.add_argument("--updates", type=int, default=DistillConfig.updates)
    parser.add_argument("--beta", type=float, default=DistillConfig.beta)
    parser.add_argument("--hidden-dim", type=int, default=DistillConfig.hidden_dim)
    parser.add_argument("--seed", type=int, default=0, help="env seed (the map) and DistillConfig.seed")
    parser.add_argument("--eval-teams", type=int, default=256)
    parser.add_argument("--save", type=Path, default=None, help="directory for the distilled actors (.pt per setting)")
    parser.add_argument("--probe", type=Path, default=None, help="a DA-IM run directory to probe")
    parser.add_argument("--load", type=Path, default=None, help="saved actors for --probe (skips distilling)")
    parser.add_argument("--probe-episodes", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    base = DistillConfig(
        rounds=args.rounds, teams=args.teams, updates=args.updates, beta=args.beta, hidden_dim=args.hidden_dim, seed=args.seed
    )
    if args.probe is not None:
        _probe_main(args, base)
        return
    radii = RADII if args.radius == "both" else (args.radius,)
    table = []
    for problem in args.problems:
        for coupling in args.couplings:
            for radius in radii:
                cfg = DistillConfig(**{**asdict(base), "obs_radius": radius})
                mining = MiningConfig.from_name(problem, coupling=coupling)
                print(f"# {problem} c={coupling}, observation radius {radius}")
                clock = time.perf_counter()
                env = MiningEnv(mining, num_envs=cfg.teams, seed=args.seed)
                flat, history = distill(env, cfg)
                seconds = time.perf_counter() - clock
                actor = ActorConfig(obs_dim=mining.obs_dim, hidden_dim=cfg.hidden_dim)
                eval_env = MiningEnv(mining, num_envs=args.eval_teams, seed=args.seed)  # same map, fresh spawns
                eval_env.set_rng_state({**eval_env.get_rng_state(), "generator": torch.Generator().manual_seed(args.seed + 10_000).get_state()})
                phi = evaluate(eval_env, actor, flat, obs_radius=radius)
                table.append((problem, coupling, radius, phi, history[-1], seconds))
                print(
                    f"  distilled phi {phi['distilled'].mean():.3f} (best {phi['distilled'].max():.3f}), heuristic "
                    f"{phi['heuristic'].mean():.3f}, random actors {phi['random'].mean():.3f}; {seconds:.0f} s"
                )
                if args.save is not None:
                    _save(args.save / f"{problem}-c{coupling}-{radius}.pt", flat, actor, mining, cfg, phi)
    print(
        f"\n{base.rounds} DAgger rounds x {base.teams} teams x 50 steps, {base.updates} Adam steps per round, "
        f"beta {base.beta}; phi over {args.eval_teams} evaluation teams on the map of env seed {args.seed}\n"
    )
    print(
        "| problem | c | observation radius | distilled phi mean | distilled phi best | share of teams >= 0.9 | "
        "heuristic phi mean | random actors phi mean | final imitation loss | distil time (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for problem, coupling, radius, phi, last, seconds in table:
        shown = "[8, 12] (default)" if radius == "default" else f"{UNLIMITED_RADIUS:g} (unlimited)"
        d = phi["distilled"]
        print(
            f"| {problem} | {coupling} | {shown} | {d.mean():.3f} | {d.max():.3f} | {(d >= 0.9).float().mean():.1%} | "
            f"{phi['heuristic'].mean():.3f} | {phi['random'].mean():.3f} | {last['loss_after']:.4f} | {seconds:.0f} |"
        )


if __name__ == "__main__":
    main()
