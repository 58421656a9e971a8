"""``MiningEnv``: the paper's two asymmetric mining problems as one batched TorchRL ``EnvBase``.

One env index is one team. Everything is vectorized over ``(num_envs, team_size, num_ores)``; there is no
Python loop over envs, agents or ores. The rules implemented here are specified in ``docs/environments.md``
and checked against the pure-Python oracle in ``tests/reference_mining.py``.

Order within a step (paper sections 4.1, 4.2, 4.4.1):

1. clip the action to [-1, 1], move every agent by ``max_speed * (dx, dy)``, clip to the world;
2. ore transitions, at most one per ore, judged on the stage at the start of the step: an ore advances when,
   for every class the rules require at its stage, at least ``coupling`` agents of that class lie within
   ``interaction_radius`` (raw distance ``<=``) and fire (third action component ``> 0``);
3. observations (equations 2 and 3), dense rewards r_d and the team fitness phi (equation 4, normalized to
   [0, 1]) on the new state; the team reward is the increase of phi, and the agents' reward is r_d, the team
   reward or a mix of the two (``MiningConfig.agent_reward``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import ClassVar, NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from daim_torchrl import keys
from daim_torchrl.envs.config import NUM_CLASSES, MiningConfig, mining_rules


def quadrant(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """Quadrant index of the offset (dx, dy) = other minus self.

    q0: dx>=0, dy>=0; q1: dx<0, dy>=0; q2: dx<0, dy<0; q3: dx>=0, dy<0. Same shape as ``dx``, int64.
    """
    return _quadrant_float(dx, dy).long()


def _quadrant_float(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """:func:`quadrant` as integer-valued float32: ``left + below * (3 - 2 * left)``."""
    left = _less(dx, 0.0)
    return torch.addcmul(left, _less(dy, 0.0), left.mul(-2.0).add_(3.0))


class StepTensors(NamedTuple):
    """What :meth:`MiningEnv.step_tensors` returns (B = num_envs, S = team_size): each field is the value
    :meth:`MiningEnv.step` writes under the key named in its docstring."""

    observation: torch.Tensor
    """(B, S, obs_dim), ``("next", "agents", "observation")``."""
    agent_reward: torch.Tensor
    """(B, S, 1), ``("next", "agents", "reward")``: the agents' reward chosen by ``MiningConfig.agent_reward``
    (the dense r_d by default)."""
    reward: torch.Tensor
    """(B, 1) team reward, the increase of phi, ``("next", "team", "reward")``."""
    fitness: torch.Tensor
    """(B,) phi so far, ``("next", "team", "fitness")`` without its trailing dim."""
    class_fitness: torch.Tensor
    """(B, 3) f_i so far, ``("next", "team", "class_fitness")``."""
    terminated: torch.Tensor
    """(B, 1) bool, ``("next", "terminated")``."""
    truncated: torch.Tensor
    """(B, 1) bool, ``("next", "truncated")``."""
    in_range: torch.Tensor
    """(B, S, 1) float 0/1, ``("next", "agents", "in_range")`` with a trailing dim."""


class MiningEnv(EnvBase):
    """Batched cooperative / common interest mining (paper sections 4.1, 4.2). Batch size ``[num_envs]``.

    Keys (all in :mod:`daim_torchrl.keys`), with B = ``num_envs``, S = ``team_size``, K = ``num_ores``:

    * action ``("agents", "action")`` (B, S, 3) float32 in [-1, 1]: (dx, dy, fire). Finite out-of-range values
      are clipped; NaN/inf raise ``ValueError``.
    * observation ``("agents", "observation")`` (B, S, obs_dim): 4 quadrants x (3 classes + ore kinds).
    * ``("agents", "reward")`` (B, S, 1), the only reward key (``env.reward_key``): by default
      (``MiningConfig.agent_reward="dense"``) the dense island reward r_d = 1/max(d, 1) to the closest ore the
      class can advance alone, 0 if none; ``"team"``: the team reward for every agent; ``"mixed"``:
      ``(1 - w) * r_d + w * team reward`` with ``w = team_reward_weight``.
    * ``("team", "reward")`` (B, 1): team reward, the increase of phi this step (0 at reset). An observation
      entry, so that the env declares a single reward key.
    * ``("team", "fitness")`` (B, 1): phi so far (refined value / total value, equation 4);
      ``("team", "class_fitness")`` (B, 3): f_i, ore transitions each class took part in (Algorithm 2 line 13).
    * ``"done"``, ``"terminated"`` (every ore refined), ``"truncated"`` (``max_steps`` reached): (B, 1) bool,
      at the root only (as VMAS; expand them to (B, S, 1) where a loss wants the reward's shape).
    * ``("agents", "in_range")`` (B, S) float 0/1: whether at the last step the agent stood within
      ``interaction_radius`` of an ore at a stage its class acts on (where its firing counts towards the ore's
      transition); 0 at reset. Not part of the observation vector.
    * state: ``("agents", "class" | "position" | "observation_radius")``,
      ``("ores", "position" | "kind" | "stage" | "value")``; ``reset(td)`` honours any of them as overrides.

    Args:
        config: the problem; see :class:`MiningConfig`.
        num_envs: number of teams B.
        device: torch device of every tensor.
        seed: seed of the env's own generator (maps, spawns, radii). ``None`` draws one from torch's global RNG.
        compile_rules: run the step's tensor code (:meth:`_advance_eager`, the rules without TorchRL's
            bookkeeping) and the reset's observation through ``torch.compile``: the same results to float
            tolerance, faster per step on CPU, after a one-off compilation on the first step (figures in
            docs/performance.md). TorchRL's own
            ``compile=`` constructor keyword (:meth:`EnvBase.compile`, the whole ``step_and_maybe_reset``) also
            works, but ran about 2x slower than eager here (graph breaks on the TensorDict bookkeeping).

    Examples:
        >>> from daim_torchrl.envs import make_env
        >>> env = make_env("common_interest_mining", num_envs=8, seed=0)
        >>> td = env.rollout(50, break_when_any_done=False)
        >>> td["next", "team", "fitness"].shape
        torch.Size([8, 50, 1])
        >>> env.reward_key, env.n_agents
        (('agents', 'reward'), 12)
    """

    batch_locked = True

    def __init__(
        self,
        config: MiningConfig | None = None,
        *,
        num_envs: int = 1,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        compile_rules: bool = False,
    ) -> None:
        if config is None:
            config = MiningConfig.cooperative()
        if not isinstance(config, MiningConfig):
            raise TypeError(f"config must be a MiningConfig, got {type(config).__name__}")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if not isinstance(compile_rules, bool):
            raise TypeError(f"compile_rules must be a bool, got {type(compile_rules).__name__}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.config = config
        self.num_envs = num_envs
        self.team_size: int = config.team_size  # type: ignore[assignment]
        self.num_ores = config.num_ores
        self.num_kinds = config.num_kinds
        self.rules = mining_rules(config.problem, self.device)
        self._kind_values = torch.tensor(config.ore_values, dtype=torch.float32, device=self.device)
        self._kind_list = torch.repeat_interleave(
            torch.arange(self.num_kinds, device=self.device),
            torch.tensor(config.ore_counts, device=self.device),
        )  # (K,)
        # 0/1 float tables (masks are multiplied in, see _observe).
        self._not_self = 1.0 - torch.eye(self.team_size, device=self.device)  # (S, S)
        self._codes = self.num_kinds * (config.num_stages + 1)  # (kind, stage) codes per class
        self._senses_table = self.rules.senses.reshape(-1).float()  # (3 * codes,): [class, kind, stage]
        self._rewarded_table = self.rules.rewarded.reshape(-1).float()
        self._required_table = self.rules.required.reshape(-1, NUM_CLASSES)  # (kinds * stages, 3) bool
        self._class_ids = torch.arange(NUM_CLASSES, device=self.device)
        self._default_classes = torch.tensor(config.default_classes, dtype=torch.long, device=self.device)
        self.compile_rules = compile_rules
        # The step's tensor code: eager, or fused by torch.compile (fixed shapes; compiled on the first step).
        self._advance = torch.compile(self._advance_eager, dynamic=False) if compile_rules else self._advance_eager
        self._observe_state = torch.compile(self._observe, dynamic=False) if compile_rules else self._observe
        # The policy and the rules in one graph (act_and_step); compiled once per policy function.
        self._act_advance = (
            torch.compile(self._act_advance_eager, dynamic=False) if compile_rules else self._act_advance_eager
        )
        self._obs: torch.Tensor | None = None  # observation of the current state, for act_and_step
        self._make_specs()
        self._generator = torch.Generator(device=self.device)
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)
        self._state = self._fresh_state(torch.ones(num_envs, dtype=torch.bool, device=self.device), None)

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        cfg = self.config
        S, K = self.team_size, self.num_ores
        w = cfg.world_size
        lo, hi = cfg.observation_radius_range
        self.full_observation_spec_unbatched = Composite(
            {
                keys.AGENTS: Composite(
                    observation=Unbounded(shape=(S, cfg.obs_dim), dtype=torch.float32),
                    **{
                        "class": Categorical(NUM_CLASSES, shape=(S,), dtype=torch.long),
                        "position": Bounded(0.0, w, shape=(S, 2), dtype=torch.float32),
                        "observation_radius": Bounded(lo, hi, shape=(S,), dtype=torch.float32),
                        "in_range": Bounded(0.0, 1.0, shape=(S,), dtype=torch.float32),
                    },
                    shape=(S,),
                ),
                keys.ORES: Composite(
                    position=Bounded(0.0, w, shape=(K, 2), dtype=torch.float32),
                    kind=Categorical(self.num_kinds, shape=(K,), dtype=torch.long),
                    stage=Categorical(cfg.num_stages + 1, shape=(K,), dtype=torch.long),
                    value=Unbounded(shape=(K,), dtype=torch.float32),
                    shape=(K,),
                ),
                keys.TEAM: Composite(
                    fitness=Bounded(0.0, 1.0, shape=(1,), dtype=torch.float32),
                    class_fitness=Unbounded(shape=(NUM_CLASSES,), dtype=torch.float32),
                    reward=Unbounded(shape=(1,), dtype=torch.float32),
                ),
            }
        )
        self.full_action_spec_unbatched = Composite(
            {
                keys.AGENTS: Composite(
                    action=Bounded(-1.0, 1.0, shape=(S, 3), dtype=torch.float32),
                    shape=(S,),
                )
            }
        )
        self.full_reward_spec_unbatched = Composite(
            {keys.AGENTS: Composite(reward=Unbounded(shape=(S, 1), dtype=torch.float32), shape=(S,))}
        )
        self.full_done_spec_unbatched = Composite(
            {
                name: Categorical(2, shape=(1,), dtype=torch.bool)
                for name in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)
            }
        )

    # ------------------------------------------------------------------ seeding and layouts
    def _set_seed(self, seed: int | None) -> None:
        """Reseed the env's generator and redraw the shared ore map."""
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._generator.manual_seed(int(seed))
        self._layout = self._draw_layouts(1)

    @property
    def layout(self) -> dict[str, torch.Tensor]:
        """The shared ore map (a copy): ``"position"`` (1, K, 2), ``"kind"`` (1, K), ``"value"`` (1, K)."""
        return {k: v.clone() for k, v in self._layout.items()}

    def set_layout(self, layout: dict[str, torch.Tensor]) -> None:
        """Use another env's shared ore map (:attr:`layout` of an env of the same problem): the same problem
        instance, with this env's own spawns and observation radii. Raises ``ValueError`` on another shape or
        ore kinds that do not match ``ore_counts``."""
        want = {k: tuple(v.shape) for k, v in self._layout.items()}
        got = {k: tuple(layout[k].shape) for k in want if k in layout}
        if got != want:
            raise ValueError(f"set_layout: expected a layout with shapes {want}, got {got}")
        kinds = torch.bincount(layout["kind"].reshape(-1).long(), minlength=len(self.config.ore_counts))
        if kinds.tolist() != list(self.config.ore_counts):
            raise ValueError(f"set_layout: the layout's ore kinds {kinds.tolist()} differ from ore_counts {self.config.ore_counts}")
        self._layout = {k: layout[k].to(self.device).clone() for k in want}

    def _rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self._generator, device=self.device)

    def _draw_layouts(self, n: int) -> dict[str, torch.Tensor]:
        """Draw ``n`` ore maps: positions (n, K, 2), kinds (n, K), values (n, K).

        Ores lie at evenly spread angles (random rotation, jitter of a quarter sector) and at a distance from the
        world centre uniform in ``ore_distance_range``; kinds are a random permutation of ``ore_counts``.
        """
        cfg = self.config
        K = self.num_ores
        sector = 2 * math.pi / K
        angle = (
            self._rand(n, 1) * 2 * math.pi
            + torch.arange(K, device=self.device) * sector
            + (self._rand(n, K) - 0.5) * 0.5 * sector
        )
        dlo, dhi = cfg.ore_distance_range
        dist = dlo + (dhi - dlo) * self._rand(n, K)
        centre = cfg.world_size / 2
        pos = centre + dist.unsqueeze(-1) * torch.stack([angle.cos(), angle.sin()], -1)
        pos = pos.clamp(0.0, cfg.world_size)
        perm = self._rand(n, K).argsort(-1)
        kind = self._kind_list[perm]
        return {"position": pos, "kind": kind, "value": self._kind_values[kind]}

    def _fresh_state(self, mask: torch.Tensor, overrides: TensorDictBase | None) -> dict[str, torch.Tensor]:
        """New episode state for the rows where ``mask`` (B,) is True, others kept; overrides applied."""
        cfg = self.config
        B, S = self.num_envs, self.team_size
        r = cfg.spawn_radius * self._rand(B, S).sqrt()
        a = 2 * math.pi * self._rand(B, S)
        centre = cfg.world_size / 2
        fresh = {
            "class": self._default_classes.expand(B, S),
            "position": centre + r.unsqueeze(-1) * torch.stack([a.cos(), a.sin()], -1),
        }
        lo, hi = cfg.observation_radius_range
        fresh["observation_radius"] = lo + (hi - lo) * self._rand(B, S)
        layout = self._draw_layouts(B) if cfg.randomize_layout else self._layout
        fresh["ore_position"] = layout["position"].expand(B, -1, -1)
        fresh["ore_kind"] = layout["kind"].expand(B, -1)
        fresh["ore_value"] = layout["value"].expand(B, -1)
        fresh["ore_stage"] = torch.zeros(B, self.num_ores, dtype=torch.long, device=self.device)
        if overrides is not None:
            self._apply_overrides(fresh, overrides)
        old = getattr(self, "_state", None)
        if old is None:
            state = {k: v.clone() for k, v in fresh.items()}
        else:
            state = {k: _where_rows(mask, fresh[k], old[k]) for k in fresh}
        zeros_f = torch.zeros(B, NUM_CLASSES, device=self.device)
        state["class_fitness"] = zeros_f if old is None else _where_rows(mask, zeros_f, old["class_fitness"])
        zeros_s = torch.zeros(B, dtype=torch.long, device=self.device)
        state["step_count"] = zeros_s if old is None else _where_rows(mask, zeros_s, old["step_count"])
        zeros_r = torch.zeros(B, S, device=self.device)
        state["in_range"] = zeros_r if old is None else _where_rows(mask, zeros_r, old["in_range"])
        state["fitness"] = self._fitness(state)
        return state

    _OVERRIDES: ClassVar[dict[tuple[str, str], str]] = {
        keys.AGENT_CLASS: "class",
        keys.AGENT_POSITION: "position",
        keys.OBSERVATION_RADIUS: "observation_radius",
        keys.ORE_POSITION: "ore_position",
        keys.ORE_KIND: "ore_kind",
        keys.ORE_STAGE: "ore_stage",
        keys.ORE_VALUE: "ore_value",
    }

    def _apply_overrides(self, fresh: dict[str, torch.Tensor], td: TensorDictBase) -> None:
        """Validate and write the state overrides found in ``td`` into ``fresh`` (in place on the dict)."""
        cfg = self.config
        B, S, K = self.num_envs, self.team_size, self.num_ores
        shapes = {
            "class": (B, S),
            "position": (B, S, 2),
            "observation_radius": (B, S),
            "ore_position": (B, K, 2),
            "ore_kind": (B, K),
            "ore_stage": (B, K),
            "ore_value": (B, K),
        }
        ints = {"class": NUM_CLASSES, "ore_kind": self.num_kinds, "ore_stage": cfg.num_stages + 1}
        for key, name in self._OVERRIDES.items():
            value = td.get(key, None)
            if value is None:
                continue
            value = value.to(self.device)
            shape = shapes[name]
            if value.shape != torch.Size(shape):
                raise ValueError(f"reset override {key} must have shape {shape}, got {tuple(value.shape)}")
            if name in ints:
                if value.is_floating_point() or value.dtype == torch.bool:
                    raise TypeError(f"reset override {key} must be an integer tensor, got {value.dtype}")
                value = value.long()
                if bool(((value < 0) | (value >= ints[name])).any()):
                    raise ValueError(f"reset override {key} must lie in [0, {ints[name]}), got {value.unique().tolist()}")
            else:
                if not value.is_floating_point():
                    raise TypeError(f"reset override {key} must be a floating point tensor, got {value.dtype}")
                value = value.float()
                if not bool(torch.isfinite(value).all()):
                    raise ValueError(f"reset override {key} contains NaN or inf")
                if name in ("position", "ore_position"):
                    value = value.clamp(0.0, cfg.world_size)
                elif bool((value <= 0).any()):
                    raise ValueError(f"reset override {key} must be > 0")
            fresh[name] = value
        if td.get(keys.ORE_KIND, None) is not None and td.get(keys.ORE_VALUE, None) is None:
            fresh["ore_value"] = self._kind_values[fresh["ore_kind"]]

    def _fitness(self, state: dict[str, torch.Tensor]) -> torch.Tensor:
        """phi (B,): value of refined ores over total value (equation 4, normalized)."""
        refined = state["ore_stage"] == self.config.num_stages
        total = state["ore_value"].sum(-1)
        return (state["ore_value"] * refined).sum(-1) / total

    # ------------------------------------------------------------------ reset / step
    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None:
            mask = tensordict.get(keys.RESET, None)
        if mask is None:
            mask = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        else:
            mask = mask.reshape(self.num_envs).to(self.device, torch.bool)
        self._state = self._fresh_state(mask, tensordict)
        obs, _, _ = self._observe_state(self._state)
        self._obs = obs
        false = torch.zeros(self.num_envs, 1, dtype=torch.bool, device=self.device)
        return self._output(self._state, obs, None, None, false, false)

    def _reset_proc_data(self, tensordict, tensordict_reset):
        # TorchRL merges a partial reset by keeping the *input's* values at rows not reset (zeros for keys the
        # input lacks). Our state is internal and ``_reset`` returns it for every row, so after TorchRL's
        # checks we write back the true values everywhere (done flags keep TorchRL's merge).
        out = super()._reset_proc_data(tensordict, tensordict_reset)
        if tensordict is not None:
            out.update(tensordict_reset.exclude(*self.done_keys))
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        new, obs, agent_reward, reward, terminated, truncated = self._checked_advance(
            tensordict.get(keys.ACTION, None)
        )
        return self._output(new, obs, agent_reward, reward, terminated, truncated)

    def step_tensors(self, action: torch.Tensor) -> StepTensors:
        """One step of every row, as plain tensors: the rules of :meth:`step` without TorchRL's bookkeeping.

        For batched evaluators that run many teams to episode end in a tight loop
        (:func:`daim_torchrl.rollout.evaluate_teams`): it skips building the output TensorDicts and TorchRL's
        done / reset processing, about 0.3-0.6 ms per call at 100 teams on CPU. It advances the same internal state
        as :meth:`step` (the two can be mixed) and validates ``action`` the same way; it does not reset finished
        rows.

        Args:
            action: (B, S, 3) float32, as ``("agents", "action")``.

        Returns:
            :class:`StepTensors` of the new state.
        """
        new, obs, agent_reward, reward, terminated, truncated = self._checked_advance(action)
        return StepTensors(obs, agent_reward, reward, new["fitness"], new["class_fitness"], terminated, truncated,
                           new["in_range"].unsqueeze(-1))

    def act_and_step(
        self, policy: Callable[..., torch.Tensor], *args: torch.Tensor
    ) -> tuple[torch.Tensor, StepTensors]:
        """Act on the current observation and step: ``step_tensors(policy(obs, *args))`` in one call.

        With ``compile_rules`` the policy is traced into the step's compiled graph, so that the forward of the
        policies and the rules of the env run as one fused program per step (one compilation per distinct
        ``policy`` function; ``args`` are its tensor inputs, e.g. the weights of
        :meth:`GatheredPolicies.functional <daim_torchrl.policies.gathered.GatheredPolicies.functional>`). Without it,
        the two run one after the other. Actions are validated as in :meth:`step`.

        Args:
            policy: a pure tensor function, ``(B, S, obs_dim)`` observation (and ``args``) to ``(B, S, 3)`` actions.
            args: tensors passed to ``policy`` after the observation.

        Returns:
            the actions ``(B, S, 3)`` (as returned by ``policy``, before clipping) and the :class:`StepTensors` of
            the new state.

        Raises:
            RuntimeError: the env was never reset.
        """
        if self._obs is None:
            raise RuntimeError("act_and_step needs a current observation: reset the env first")
        action, *advanced = self._act_advance(self._state, self._obs, policy, *args)
        new, obs, agent_reward, reward, terminated, truncated = self._commit(*advanced)
        return action, StepTensors(
            obs, agent_reward, reward, new["fitness"], new["class_fitness"], terminated, truncated,
            new["in_range"].unsqueeze(-1),
        )

    def _act_advance_eager(self, st: dict[str, torch.Tensor], obs: torch.Tensor, policy, *args: torch.Tensor):
        """``policy(obs, *args)`` then :meth:`_advance_eager`, pure tensor code (compiled by :meth:`act_and_step`)."""
        action = self._check_action(policy(obs, *args))
        return (action, *self._advance_eager(st, action))

    def _checked_advance(self, action: torch.Tensor | None):
        """Validate ``action``, advance the state by one step and commit it; a bad action changes nothing."""
        return self._commit(*self._advance(self._state, self._check_action(action)))

    def _commit(self, finite: torch.Tensor, new: dict[str, torch.Tensor], *rest: torch.Tensor):
        """Make a step's new state current, unless an action was not finite (then raise and keep the old one).

        Takes what :meth:`_advance_eager` returns; returns it without ``finite``.
        """
        if not bool(finite):
            raise ValueError(f"action {keys.ACTION} contains NaN or inf")
        self._state, self._obs = new, rest[0]
        return (new, *rest)

    def _advance_eager(self, st: dict[str, torch.Tensor], action: torch.Tensor):
        """One step on state ``st`` with ``action`` (B, S, 3): the whole rule set, pure tensor code.

        Returns whether every action value is finite (a 0-dim bool; the caller raises and discards the step when
        not), the new state dict, obs (B, S, obs_dim), the agents' reward (B, S, 1) (see
        :meth:`_agent_reward`), the team reward (B, 1), terminated and truncated (B, 1). ``MiningEnv(compile_rules=True)`` runs this function through ``torch.compile``.
        """
        cfg = self.config
        S = self.team_size
        finite = torch.isfinite(action).all()
        action = action.clamp(-1.0, 1.0)
        position = (st["position"] + cfg.max_speed * action[..., :2]).clamp(0.0, cfg.world_size)
        new = dict(st)
        new["position"] = position
        geometry = _geometry(position, st["ore_position"])
        ore_dist = geometry[2][..., S:]  # (B, S, K)

        # Ore transitions on the stage at the start of the step.
        stage = st["ore_stage"]
        ns = cfg.num_stages
        active = stage < ns
        code = st["ore_kind"] * ns + stage.clamp(max=ns - 1)  # (B, K) row of the (kind, stage) rule table
        required = self._required_table[code] & active.unsqueeze(-1)  # (B, K, 3)
        fire = (action[..., 2:] > 0).float()  # (B, S, 1)
        near = _less_equal(ore_dist, cfg.interaction_radius)  # (B, S, K) 0/1
        onehot = (st["class"].unsqueeze(-1) == self._class_ids).float()  # (B, S, 3)
        # in range: near an ore whose stage needs the agent's class. bmm counts, per agent and class, the near ores
        # that need the class (B, S, 3); the agent's own class's count is picked by the one-hot: (B, S)
        new["in_range"] = (torch.bmm(near, required.float()) * onehot).sum(-1).clamp_(max=1.0)
        acting = near.mul_(fire)  # (B, S, K) 0/1, in place: near is not read again
        count = torch.bmm(acting.transpose(1, 2), onehot)  # (B, K, 3): firing agents per class
        met = (count >= cfg.coupling) | ~required
        advance = met.all(-1) & required.any(-1)  # (B, K)
        new["ore_stage"] = stage + advance.long()
        # +1 per required class per transition; summed over the innermost axis (K), which compiles far better.
        took_part = advance.unsqueeze(1) & required.transpose(1, 2)  # (B, 3, K)
        new["class_fitness"] = st["class_fitness"] + took_part.sum(-1).float()
        new["step_count"] = st["step_count"] + 1
        new["fitness"] = self._fitness(new)

        obs, dense, refined = self._observe(new, geometry)
        reward = (new["fitness"] - st["fitness"]).unsqueeze(-1)
        terminated = refined.all(-1, keepdim=True)
        truncated = (new["step_count"] >= cfg.max_steps).unsqueeze(-1)
        return finite, new, obs, self._agent_reward(dense, reward), reward, terminated, truncated

    def _agent_reward(self, dense: torch.Tensor, reward: torch.Tensor) -> torch.Tensor:
        """``("agents", "reward")`` (B, S, 1) from the dense r_d (B, S, 1) and the team reward (B, 1), by
        ``MiningConfig.agent_reward``. "dense" returns ``dense`` itself (the islands' reward, bit for bit)."""
        mode = self.config.agent_reward
        if mode == "dense":
            return dense
        team = reward.unsqueeze(1).expand_as(dense)
        if mode == "team":
            return team.clone()
        w = self.config.team_reward_weight
        return dense * (1.0 - w) + team * w

    def _check_action(self, action: torch.Tensor | None) -> torch.Tensor:
        shape = (self.num_envs, self.team_size, 3)
        if action is None:
            raise ValueError(f"step needs the action key {keys.ACTION} of shape {shape}")
        if not isinstance(action, torch.Tensor):
            raise TypeError(f"action {keys.ACTION} must be a torch.Tensor, got {type(action).__name__}")
        if action.dtype != torch.float32:
            raise TypeError(f"action {keys.ACTION} must be float32 (the action spec's dtype), got {action.dtype}")
        if action.shape != torch.Size(shape):
            raise ValueError(f"action {keys.ACTION} must have shape {shape}, got {tuple(action.shape)}")
        # Finiteness is checked inside the step itself (_advance_eager), which also clips to [-1, 1].
        return action.to(self.device)

    def _observe(self, st: dict[str, torch.Tensor], geometry: tuple[torch.Tensor, ...] | None = None):
        """Observations (equations 2, 3), dense rewards r_d and the refined mask, on state ``st``.

        Agents and ores are handled as one axis of N = S + K entities: one weight per (observer, entity) pair,
        1/max(d, 1) for agents and v/max(d, 1) for ores, zero outside the observation radius or for entities
        the observer does not sense, is scattered into its (class or kind, quadrant) slot by one
        ``scatter_add_``. Masks are kept as 0/1 float tensors and multiplied in: on CPU, boolean ``where`` /
        ``masked_fill`` over (B, S, N) cost 10-20x a float multiply (docs/performance.md).

        Args:
            st: state dict (see :attr:`state`).
            geometry: :func:`_geometry` of ``st`` if already computed.

        Returns:
            obs (B, S, obs_dim), dense reward (B, S, 1), refined (B, K) bool.
        """
        B, S = self.num_envs, self.team_size
        pos, class_index, radius = st["position"], st["class"], st["observation_radius"]
        kind, stage = st["ore_kind"], st["ore_stage"]
        if geometry is None:
            geometry = _geometry(pos, st["ore_position"])
        dx, dy, dist = geometry
        # Per-(observer class, ore kind, ore stage) tables, looked up per (agent, ore) pair (B, S, K).
        pair = (class_index * self._codes).unsqueeze(-1) + (kind * (self.config.num_stages + 1) + stage).unsqueeze(1)
        sensed_ore = self._senses_table[pair]
        target = self._rewarded_table[pair]

        clamped = dist.clamp(min=1.0)  # max(d, 1), (B, S, N)
        # Dense reward r_d: closest ore the class can advance alone, whatever the observation radius, i.e. the
        # largest 1/max(d, 1) over those ores (0 when there is none).
        dense = (target / clamped[..., S:]).amax(-1, keepdim=True)
        # Equation 2 counts every other agent; equation 3 the ores at the stage the observer's class acts on.
        sensed = torch.cat([self._not_self.expand(B, S, S), sensed_ore], 2)  # (B, S, N) 0/1
        numerator = torch.cat([torch.ones_like(st["ore_value"][:, :1]).expand(B, S), st["ore_value"]], 1)
        # 1/max(d, 1) for agents, v/max(d, 1) for ores, 0 outside the radius or for what is not sensed
        weight = _less_equal(dist, radius.unsqueeze(-1)) * sensed * (numerator.unsqueeze(1) / clamped)
        # Slot of each pair: 4 * block (agent class, then 3 + ore kind) + quadrant (q0..q3, see quadrant()).
        block = (torch.cat([class_index, kind + NUM_CLASSES], 1) * 4).float().unsqueeze(1)  # (B, 1, N)
        slot = (_quadrant_float(dx, dy) + block).long()
        obs = torch.zeros(B, S, self.config.obs_dim, device=self.device).scatter_add_(2, slot, weight)
        refined = stage == self.config.num_stages
        return obs, dense, refined

    def _output(self, st, obs, agent_reward, reward, terminated, truncated) -> TensorDict:
        """Pack state, observation and rewards into the output TensorDict.

        At reset (``reward`` None) the team reward is 0 and there is no ``("agents", "reward")``.
        """
        B, S, K = self.num_envs, self.team_size, self.num_ores
        team_reward = reward if reward is not None else torch.zeros(B, 1, device=self.device)
        agents = {
            "observation": obs,
            "class": st["class"],
            "position": st["position"],
            "observation_radius": st["observation_radius"],
            "in_range": st["in_range"],
        }
        out = TensorDict(
            {
                keys.AGENTS: TensorDict(agents, batch_size=(B, S), device=self.device),
                keys.ORES: TensorDict(
                    {
                        "position": st["ore_position"],
                        "kind": st["ore_kind"],
                        "stage": st["ore_stage"],
                        "value": st["ore_value"],
                    },
                    batch_size=(B, K),
                    device=self.device,
                ),
                keys.TEAM: TensorDict(
                    {
                        "fitness": st["fitness"].unsqueeze(-1),
                        "class_fitness": st["class_fitness"],
                        "reward": team_reward,
                    },
                    batch_size=(B,),
                    device=self.device,
                ),
                keys.DONE: terminated | truncated,
                keys.TERMINATED: terminated,
                keys.TRUNCATED: truncated,
            },
            batch_size=(B,),
            device=self.device,
        )
        if reward is not None:
            out.set(keys.AGENT_REWARD, agent_reward)
        return out

    # ------------------------------------------------------------------ checkpointing
    def get_rng_state(self) -> dict[str, torch.Tensor]:
        """Generator state and shared map: with :meth:`set_rng_state`, resumes the same stream of episodes."""
        return {"generator": self._generator.get_state(), **{f"layout_{k}": v.clone() for k, v in self._layout.items()}}

    def set_rng_state(self, state: dict[str, torch.Tensor]) -> None:
        self._generator.set_state(state["generator"])
        self._layout = {k: state[f"layout_{k}"].to(self.device) for k in ("position", "kind", "value")}

    # ------------------------------------------------------------------ inspection
    @property
    def n_agents(self) -> int:
        """Agents per team, ``config.team_size`` (the name VMAS and TorchRL's multi-agent scripts use)."""
        return self.team_size

    @property
    def state(self) -> dict[str, torch.Tensor]:
        """Current internal state (read-only view; tensors are never modified in place)."""
        return dict(self._state)

    def render(self, index: int = 0, *, size: int = 400, **kwargs):
        """RGB array (size, size, 3) uint8 of env row ``index``; ``kwargs`` go to
        :func:`daim_torchrl.envs.rendering.render_state` (``crop``, ``show_radius``)."""
        from daim_torchrl.envs.rendering import render_state

        return render_state(self, index, size=size, **kwargs)


def _geometry(position: torch.Tensor, ore_position: torch.Tensor):
    """Offsets and raw distances from every agent to every entity (the S agents, then the K ores).

    Args:
        position: (B, S, 2) agent positions.
        ore_position: (B, K, 2) ore positions.

    Returns:
        dx, dy, dist: each (B, S, S + K); dx, dy are other minus self.
    """
    ex = torch.cat([position[..., 0], ore_position[..., 0]], 1)  # (B, S + K)
    ey = torch.cat([position[..., 1], ore_position[..., 1]], 1)
    dx = ex.unsqueeze(1) - position[..., 0].unsqueeze(2)
    dy = ey.unsqueeze(1) - position[..., 1].unsqueeze(2)
    return dx, dy, (dx * dx + dy * dy).sqrt_()


def _compare(op, a: torch.Tensor, b: torch.Tensor | float) -> torch.Tensor:
    """``op(a, b)`` (``torch.lt`` / ``torch.le``) as a 0/1 float32 tensor of ``a``'s shape (``b`` broadcasts to it),
    with no boolean intermediate: on CPU a comparison written straight into float32 costs a third of one into bool.
    Under ``torch.compile`` the plain expression is used (it fuses; ``out=`` would not)."""
    if torch.compiler.is_compiling():
        return op(a, b).float()
    return op(a, b, out=torch.empty(a.shape, dtype=torch.float32, device=a.device))


def _less(a: torch.Tensor, b: torch.Tensor | float) -> torch.Tensor:
    """``a < b`` as 0/1 float32; see :func:`_compare`."""
    return _compare(torch.lt, a, b)


def _less_equal(a: torch.Tensor, b: torch.Tensor | float) -> torch.Tensor:
    """``a <= b`` as 0/1 float32; see :func:`_compare`."""
    return _compare(torch.le, a, b)


def _where_rows(mask: torch.Tensor, new: torch.Tensor, old: torch.Tensor) -> torch.Tensor:
    """Row-wise select: ``new`` where ``mask`` (B,) is True, else ``old``; returns a fresh tensor."""
    m = mask.reshape(-1, *([1] * (new.dim() - 1)))
    return torch.where(m, new, old)
