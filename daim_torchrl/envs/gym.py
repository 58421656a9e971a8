"""Gymnasium adapter: one mining team as a ``gymnasium.Env``, and the two registered ids.

TorchRL's ``EnvBase.register_gym`` only handles flat single-agent envs, so the batched multi-agent
:class:`~daim_torchrl.envs.MiningEnv` gets this small adapter instead. It wraps a ``MiningEnv`` with
``num_envs=1``: the observation is the whole team's ``(team_size, obs_dim)`` array, the action the whole team's
``(team_size, 3)`` array, and the reward is the team reward ``("team", "reward")``, whose episode sum is the
team fitness phi.

Importing this module registers (idempotently, see :func:`register_envs`), each with
``max_episode_steps=50`` (the paper's episode length, :attr:`MiningConfig.max_steps`):

* ``daim_torchrl/CooperativeMining-v0`` (cooperative mining, paper section 4.1);
* ``daim_torchrl/CommonInterestMining-v0`` (common interest mining, paper section 4.2).

Keyword arguments of ``gymnasium.make`` are :class:`~daim_torchrl.envs.MiningConfig` overrides (plus
``render_mode``, ``render_size``, ``seed``, ``device``); any other name raises ``TypeError("... unexpected
keyword argument 'name'")``, the error TorchRL's ``GymEnv`` expects when it retries without ``frameskip``, so
``torchrl.envs.GymEnv(id)`` builds both ids. Gymnasium 1.x has no plugin loader (it reads no
``gymnasium.envs`` entry points), so import this module first, or use gymnasium's ``"module:id"`` form:
``gymnasium.make("daim_torchrl.envs.gym:daim_torchrl/CommonInterestMining-v0")`` needs no import.

Examples:
    >>> import gymnasium
    >>> import daim_torchrl.envs.gym  # registers the ids
    >>> env = gymnasium.make("daim_torchrl/CooperativeMining-v0", coupling=2)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, env.action_space.shape
    ((8, 16), (8, 3))
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> sorted(info)
    ['agent_reward', 'class_fitness', 'fitness', 'step_count']
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.envs.config import MiningConfig
from daim_torchrl.envs.mining import MiningEnv

#: Registered gymnasium id -> problem name (a :class:`MiningConfig` preset).
GYM_IDS: dict[str, str] = {
    "daim_torchrl/CooperativeMining-v0": "cooperative_mining",
    "daim_torchrl/CommonInterestMining-v0": "common_interest_mining",
}

#: ``max_episode_steps`` of the registered specs (gymnasium's ``TimeLimit``), the default ``max_steps``.
MAX_EPISODE_STEPS = 50

#: ``reset(options=...)`` names -> the state key they override for that reset (see ``MiningEnv.reset``).
RESET_OPTIONS: dict[str, tuple[str, str]] = {
    "class": keys.AGENT_CLASS,
    "position": keys.AGENT_POSITION,
    "observation_radius": keys.OBSERVATION_RADIUS,
    "ore_position": keys.ORE_POSITION,
    "ore_kind": keys.ORE_KIND,
    "ore_stage": keys.ORE_STAGE,
    "ore_value": keys.ORE_VALUE,
}


class MiningGymEnv(gymnasium.Env):
    """One team of a mining problem as a gymnasium env.

    Spaces, with S = ``team_size``:

    * observation: ``Box(0, inf, (S, obs_dim), float32)``, row ``s`` is slot ``s``'s density vector
      (equations 2 and 3; CM ``obs_dim`` 16, CIM 24);
    * action: ``Box(-1, 1, (S, 3), float32)``, row ``s`` is slot ``s``'s ``(dx, dy, fire)``; finite out-of-range
      values are clipped, NaN/inf raise ``ValueError``.

    ``step`` returns the team reward (increase of phi this step, ``("team", "reward")`` of the wrapped env), ``terminated`` (every ore refined),
    ``truncated`` (``max_steps`` reached) and ``info`` with ``"fitness"`` (phi so far, float),
    ``"class_fitness"`` ((3,) float32, f_i of Algorithm 2 line 13), ``"agent_reward"`` ((S,) float32 dense
    rewards r_d) and ``"step_count"`` (int); ``reset`` returns the same ``info`` keys.

    ``reset(seed=s)`` reseeds the wrapped env (``MiningEnv.set_seed``), which redraws the ore map from ``s``:
    the same seed gives the same map, spawns and observation radii. ``reset(options={...})`` overrides state
    for that episode, by the names in :data:`RESET_OPTIONS` (``"class"``: (S,) ints, ``"ore_stage"``: (K,)
    ints, ...).

    Args:
        problem: "cooperative_mining" or "common_interest_mining".
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` then returns a (size, size, 3) uint8 frame).
        render_size: side of rendered frames in pixels.
        seed: seed of the wrapped env before the first ``reset(seed=...)``; ``None`` draws one.
        device: torch device of the wrapped env.
        **overrides: :class:`MiningConfig` fields (``coupling=2``, ``max_speed=3.0``, ...).

    Raises:
        TypeError: a keyword argument that is not a :class:`MiningConfig` field (named in the message, in the
            form TorchRL's ``GymEnv`` recognises for ``frameskip``).
        ValueError: unknown problem, out-of-range override, unsupported ``render_mode``.

    Examples:
        >>> env = MiningGymEnv("common_interest_mining", coupling=3, render_mode="rgb_array")
        >>> obs, info = env.reset(seed=1)
        >>> obs.shape, obs.dtype, env.render().shape
        ((12, 24), dtype('float32'), (400, 400, 3))
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        problem: str = "cooperative_mining",
        *,
        render_mode: str | None = None,
        render_size: int = 400,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        **overrides: Any,
    ) -> None:
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(MiningConfig)})
        if unknown:
            # Python's own wording: TorchRL's GymEnv drops ``frameskip`` and retries on exactly this message.
            raise TypeError(f"MiningGymEnv.__init__() got an unexpected keyword argument '{unknown[0]}'")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.config = MiningConfig.from_name(problem, **overrides)
        self.mining_env = MiningEnv(self.config, num_envs=1, device=device, seed=seed)
        self.render_mode = render_mode
        self.render_size = render_size
        S = self.mining_env.team_size
        self.observation_space = spaces.Box(0.0, np.inf, shape=(S, self.config.obs_dim), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(S, 3), dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; with ``seed``, redraw the map from it first.

        Args:
            seed: reseed the wrapped env (and ``self.np_random``) and redraw the ore map.
            options: per-episode state overrides by the names of :data:`RESET_OPTIONS`.

        Returns:
            observation (S, obs_dim) float32 and ``info``.
        """
        super().reset(seed=seed)
        if seed is not None:
            self.mining_env.set_seed(int(seed))
        td = self.mining_env.reset(self._reset_overrides(options))
        return self._observation(td), self._info(td)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance the team one step.

        Args:
            action: (S, 3) array of ``(dx, dy, fire)`` per slot, in [-1, 1] (clipped).

        Returns:
            observation (S, obs_dim) float32, team reward, terminated, truncated, ``info``.
        """
        arr = np.asarray(action)
        if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
            raise TypeError(
                f"action must be a real numeric array of shape {self.action_space.shape}, got {arr.dtype}"
            )
        tensor = torch.as_tensor(arr, dtype=torch.float32, device=self.mining_env.device).unsqueeze(0)
        td = TensorDict(
            {keys.ACTION: tensor}, batch_size=self.mining_env.batch_size, device=self.mining_env.device
        )
        nxt = self.mining_env.step(td).get(keys.NEXT)
        reward = float(nxt.get(keys.TEAM_REWARD).item())
        terminated = bool(nxt.get(keys.TERMINATED).item())
        truncated = bool(nxt.get(keys.TRUNCATED).item())
        info = self._info(nxt)
        info["agent_reward"] = nxt.get(keys.AGENT_REWARD)[0, :, 0].detach().cpu().numpy()
        return self._observation(nxt), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """(render_size, render_size, 3) uint8 frame with ``render_mode="rgb_array"``, else ``None``."""
        if self.render_mode != "rgb_array":
            return None
        return self.mining_env.render(0, size=self.render_size)

    # ------------------------------------------------------------------ helpers
    def _reset_overrides(self, options: dict[str, Any] | None) -> TensorDict | None:
        if not options:
            return None
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; known: {sorted(RESET_OPTIONS)}")
        env = self.mining_env
        # Sub-tds get the env's own nested batch sizes, so TorchRL's reset-time update keeps them as they are.
        td = TensorDict(
            {
                keys.AGENTS: TensorDict({}, batch_size=(1, env.team_size)),
                keys.ORES: TensorDict({}, batch_size=(1, env.num_ores)),
            },
            batch_size=env.batch_size,
            device=env.device,
        )
        for name, value in options.items():
            value = torch.as_tensor(np.asarray(value), device=env.device)
            try:
                td.set(RESET_OPTIONS[name], value.unsqueeze(0))
            except RuntimeError as err:
                raise ValueError(
                    f"reset option {name!r} has the wrong shape {tuple(value.shape)}: {err}"
                ) from None
        return td

    def _observation(self, td: TensorDict) -> np.ndarray:
        return td.get(keys.OBSERVATION)[0].detach().cpu().numpy().astype(np.float32, copy=False)

    def _info(self, td: TensorDict) -> dict[str, Any]:
        st = self.mining_env.state
        return {
            "fitness": float(td.get(keys.TEAM_FITNESS).item()),
            "class_fitness": td.get(keys.CLASS_FITNESS)[0].detach().cpu().numpy(),
            "agent_reward": np.zeros(self.mining_env.team_size, dtype=np.float32),
            "step_count": int(st["step_count"][0].item()),
        }


def register_envs() -> None:
    """Register the gymnasium ids of :data:`GYM_IDS` (idempotent: ids already registered are left alone)."""
    for env_id, problem in GYM_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point=MiningGymEnv,
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={"problem": problem},
        )


register_envs()
