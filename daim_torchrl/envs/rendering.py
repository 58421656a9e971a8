"""RGB frames of the mining problems, rasterized with plain numpy (no display, no matplotlib figure per frame).

One function, :func:`draw_frame`, draws plain state arrays; :func:`render_state` (the live state of one env
row, used by ``MiningEnv.render``) and :func:`render_rollout` (every step of a rollout TensorDict, for videos)
both call it.

What a frame shows (world ``y`` points up, as in the env):

* agents: filled discs in their class colour (:data:`CLASS_COLORS`, index = class id); an agent that fired its
  class action in the drawn step (``firing``) gets a black outline;
* ores: filled squares in their kind colour (:data:`ORE_COLORS`). The fill pales with the processing stage, a
  row of ``stage`` black pips sits under the square, and a refined ore gets a thick black frame and a white
  centre: fresh, partly processed and refined ores look clearly different;
* optionally a faint circle of radius ``interaction_radius`` around every ore that is not yet refined: the
  region where ``coupling`` firing agents of each required class must stand.

Examples:
    >>> from daim_torchrl.envs import make_env
    >>> env = make_env("common_interest_mining", seed=0)
    >>> _ = env.reset()
    >>> frame = env.render(0, size=200)
    >>> frame.shape, frame.dtype
    ((200, 200, 3), dtype('uint8'))
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from daim_torchrl import keys
from daim_torchrl.envs.config import MiningConfig

#: Background colour (RGB).
BACKGROUND = (250, 250, 245)
#: Colour of agent class 0, 1, 2 (CM: rover, excavator, refiner; CIM: excavator, driller, refiner).
CLASS_COLORS: tuple[tuple[int, int, int], ...] = ((31, 90, 220), (20, 150, 60), (190, 40, 170))
#: Colour of each ore kind, per problem (CM: ore; CIM: iron, calcite, gold).
ORE_COLORS: dict[str, tuple[tuple[int, int, int], ...]] = {
    "cooperative_mining": ((150, 95, 40),),
    "common_interest_mining": ((200, 50, 30), (0, 170, 190), (235, 180, 0)),
}
#: How far the fill of an ore is blended towards white at the final stage (linear in stage / num_stages).
STAGE_FADE = 0.6
#: Agent disc radius and ore square half-width, in world units.
AGENT_RADIUS = 1.0
ORE_HALF_WIDTH = 1.5
_BLACK = (0, 0, 0)
_WHITE = (255, 255, 255)


def world_to_pixel(
    xy: np.ndarray, *, world_size: float, size: int, crop: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel coordinates of world points; the pixel that contains a point is ``floor`` of them.

    Args:
        xy: world positions, shape (..., 2).
        world_size: side of the world.
        size: side of the frame in pixels.
        crop: side of the square window drawn, centred on the world centre; ``None`` for the whole world.

    Returns:
        ``(row, col)`` float arrays of shape (...,): row 0 is the top of the frame (world ``y`` is up), pixel
        ``(i, j)`` covers ``[i, i + 1) x [j, j + 1)``.
    """
    lo, scale = _view(world_size, size, crop)
    xy = np.asarray(xy, dtype=np.float64)
    col = (xy[..., 0] - lo) * scale
    row = size - (xy[..., 1] - lo) * scale
    return row, col


def draw_frame(
    *,
    agent_position: np.ndarray,
    agent_class: np.ndarray,
    ore_position: np.ndarray,
    ore_kind: np.ndarray,
    ore_stage: np.ndarray,
    config: MiningConfig,
    size: int = 400,
    firing: np.ndarray | None = None,
    show_radius: bool = True,
    crop: float | None = None,
) -> np.ndarray:
    """Draw one team's state as an RGB frame.

    Args:
        agent_position: (S, 2) float world positions.
        agent_class: (S,) int class ids in [0, 3).
        ore_position: (K, 2) float world positions.
        ore_kind: (K,) int ore kinds.
        ore_stage: (K,) int stages in [0, ``config.num_stages``].
        config: the problem (world size, number of stages, interaction radius, ore colours).
        size: side of the frame in pixels.
        firing: optional (S,) bool, agents that fired their class action (drawn with a black outline).
        show_radius: draw a faint interaction-radius circle around each ore that is not refined.
        crop: side of the square window drawn, centred on the world centre; ``None`` for the whole world.

    Returns:
        (size, size, 3) uint8 RGB array.
    """
    _check_size(size)
    agent_position = np.asarray(agent_position, dtype=np.float64).reshape(-1, 2)
    agent_class = np.asarray(agent_class, dtype=np.int64).reshape(-1)
    ore_position = np.asarray(ore_position, dtype=np.float64).reshape(-1, 2)
    ore_kind = np.asarray(ore_kind, dtype=np.int64).reshape(-1)
    ore_stage = np.asarray(ore_stage, dtype=np.int64).reshape(-1)
    ore_colors = np.asarray(ORE_COLORS[config.problem], dtype=np.float64)
    class_colors = np.asarray(CLASS_COLORS, dtype=np.float64)
    if agent_class.size and (agent_class.min() < 0 or agent_class.max() >= len(CLASS_COLORS)):
        raise ValueError(f"agent_class must lie in [0, {len(CLASS_COLORS)}), got {np.unique(agent_class)}")
    if ore_kind.size and (ore_kind.min() < 0 or ore_kind.max() >= len(ore_colors)):
        raise ValueError(f"ore_kind must lie in [0, {len(ore_colors)}), got {np.unique(ore_kind)}")

    _, scale = _view(config.world_size, size, crop)
    img = np.empty((size, size, 3), dtype=np.float64)
    img[:] = BACKGROUND
    ore_rc = np.stack(world_to_pixel(ore_position, world_size=config.world_size, size=size, crop=crop), -1)
    agent_rc = np.stack(
        world_to_pixel(agent_position, world_size=config.world_size, size=size, crop=crop), -1
    )
    ns = config.num_stages

    if show_radius:
        ring_r = config.interaction_radius * scale
        for (r, c), kind, stage in zip(ore_rc, ore_kind, ore_stage, strict=True):
            if stage < ns:
                _ring(img, r, c, ring_r, max(1.0, scale * 0.25), ore_colors[kind], alpha=0.35)

    half = max(2.0, ORE_HALF_WIDTH * scale)
    pip = max(1.0, 0.3 * scale)
    for (r, c), kind, stage in zip(ore_rc, ore_kind, ore_stage, strict=True):
        stage = min(max(int(stage), 0), ns)
        fade = STAGE_FADE * stage / ns
        fill = ore_colors[kind] * (1 - fade) + np.asarray(_WHITE) * fade
        border = max(1.0, half / 3) if stage == ns else 0.0
        if border:
            _square(img, r, c, half + border, _BLACK)
        _square(img, r, c, half, fill)
        if border:
            _square(img, r, c, half / 3, _WHITE)
        for i in range(stage):  # pips under the square: one per completed processing step
            _disc(img, r + half + border + 2.5 * pip, c + (i - (stage - 1) / 2) * 3 * pip, pip, _BLACK)

    radius = max(2.0, AGENT_RADIUS * scale)
    outline = max(1.0, radius / 3)
    fired = np.zeros(len(agent_class), dtype=bool) if firing is None else np.asarray(firing, bool).reshape(-1)
    for (r, c), class_index, f in zip(agent_rc, agent_class, fired, strict=True):
        if f:
            _disc(img, r, c, radius + outline, _BLACK)
        _disc(img, r, c, radius, class_colors[class_index])
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_state(
    env: Any, index: int = 0, *, size: int = 400, show_radius: bool = True, crop: float | None = None
) -> np.ndarray:
    """Frame of the current state of env row ``index`` (what ``MiningEnv.render`` returns).

    Args:
        env: a :class:`~daim_torchrl.envs.MiningEnv` (any device; tensors are moved to the CPU).
        index: env row (team) to draw, in ``[0, num_envs)``.
        size: side of the frame in pixels.
        show_radius: draw the interaction-radius circles.
        crop: side of the square window drawn, centred on the world centre; ``None`` for the whole world.

    Returns:
        (size, size, 3) uint8 RGB array.

    Raises:
        TypeError: ``index`` is not an integer.
        IndexError: ``index`` outside ``[0, num_envs)``.
        ValueError: ``size`` smaller than 16.
    """
    st = env.state
    _check_index(index, st["position"].shape[0])
    return draw_frame(
        agent_position=_np(st["position"][index]),
        agent_class=_np(st["class"][index]),
        ore_position=_np(st["ore_position"][index]),
        ore_kind=_np(st["ore_kind"][index]),
        ore_stage=_np(st["ore_stage"][index]),
        config=env.config,
        size=size,
        show_radius=show_radius,
        crop=crop,
    )


def render_rollout(
    env: Any,
    rollout_td: TensorDictBase,
    index: int = 0,
    *,
    size: int = 400,
    show_radius: bool = True,
    crop: float | None = None,
    include_initial: bool = False,
) -> np.ndarray:
    """Frames of one team's rollout, for videos.

    Frame ``t`` shows the state after step ``t`` (the ``"next"`` state keys); agents that fired at step ``t``
    (``("agents", "action")[..., 2] > 0``, when the action is in the rollout) are outlined.

    Args:
        env: the :class:`~daim_torchrl.envs.MiningEnv` (or a :class:`MiningConfig`) that produced the rollout.
        rollout_td: a rollout of batch shape (B, T), as ``env.rollout`` returns, or (T,) for a single team.
            It must hold ``("next", "agents", "position" | "class")`` and
            ``("next", "ores", "position" | "kind" | "stage")``.
        index: team (row of the first batch dim) to draw; must be 0 for a (T,) rollout.
        size: side of each frame in pixels.
        show_radius: draw the interaction-radius circles.
        crop: side of the square window drawn, centred on the world centre; ``None`` for the whole world.
        include_initial: also draw the state at reset (the root state keys of step 0) as the first frame.

    Returns:
        (T, size, size, 3) uint8 array, or (T + 1, size, size, 3) with ``include_initial``.

    Raises:
        TypeError: ``index`` is not an integer.
        IndexError: ``index`` outside the rollout's teams.
        ValueError: wrong batch dims, missing keys, or ``size`` smaller than 16.
    """
    config = env if isinstance(env, MiningConfig) else env.config
    if rollout_td.batch_dims == 2:
        _check_index(index, rollout_td.batch_size[0])
        td = rollout_td[index]
    elif rollout_td.batch_dims == 1:
        if not isinstance(index, (int, np.integer)) or isinstance(index, bool) or index != 0:
            raise IndexError(f"index must be 0 for a single-team (T,) rollout, got {index!r}")
        td = rollout_td
    else:
        raise ValueError(
            f"rollout_td must have batch dims (B, T) or (T,), got {tuple(rollout_td.batch_size)}"
        )

    state_keys = {
        "agent_position": keys.AGENT_POSITION,
        "agent_class": keys.AGENT_CLASS,
        "ore_position": keys.ORE_POSITION,
        "ore_kind": keys.ORE_KIND,
        "ore_stage": keys.ORE_STAGE,
    }

    def arrays(prefix: tuple[str, ...]) -> dict[str, np.ndarray]:
        out = {}
        for name, key in state_keys.items():
            value = td.get((*prefix, *key), None)
            if value is None:
                raise ValueError(f"rollout_td lacks the state key {(*prefix, *key)} needed for rendering")
            out[name] = _np(value)
        return out

    nxt = arrays((keys.NEXT,))
    action = td.get(keys.ACTION, None)
    firing = _np(action[..., 2] > 0) if action is not None else None
    frames = [
        draw_frame(
            **{name: value[t] for name, value in nxt.items()},
            config=config,
            size=size,
            firing=None if firing is None else firing[t],
            show_radius=show_radius,
            crop=crop,
        )
        for t in range(td.batch_size[0])
    ]
    if include_initial:
        first = {name: value[0] for name, value in arrays(()).items()}
        frames.insert(0, draw_frame(**first, config=config, size=size, show_radius=show_radius, crop=crop))
    if not frames:
        return np.zeros((0, size, size, 3), dtype=np.uint8)
    return np.stack(frames)


# ---------------------------------------------------------------------- helpers
def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()


def _check_index(index: Any, n: int) -> None:
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise TypeError(f"index must be an integer env row, got {type(index).__name__}")
    if not 0 <= index < n:
        raise IndexError(f"index must lie in [0, {n}) (the env rows), got {index}")


def _check_size(size: Any) -> None:
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 16:
        raise ValueError(f"size must be an integer >= 16 (pixels), got {size!r}")


def _view(world_size: float, size: int, crop: float | None) -> tuple[float, float]:
    """Lower world coordinate of the window and pixels per world unit."""
    if crop is None:
        return 0.0, size / world_size
    if not 0 < crop:
        raise ValueError(f"crop must be > 0 (world units), got {crop}")
    return world_size / 2 - crop / 2, size / crop


def _bbox(img: np.ndarray, r: float, c: float, ext: float):
    """Clipped pixel window around (r, c) of half-extent ``ext``, and the pixel-centre grids in it."""
    h, w = img.shape[:2]
    r0, r1 = max(int(np.floor(r - ext)), 0), min(int(np.ceil(r + ext)) + 1, h)
    c0, c1 = max(int(np.floor(c - ext)), 0), min(int(np.ceil(c + ext)) + 1, w)
    if r0 >= r1 or c0 >= c1:
        return None
    rr = np.arange(r0, r1)[:, None] + 0.5
    cc = np.arange(c0, c1)[None, :] + 0.5
    return (slice(r0, r1), slice(c0, c1)), rr, cc


def _disc(img: np.ndarray, r: float, c: float, radius: float, color) -> None:
    box = _bbox(img, r, c, radius)
    if box is None:
        return
    win, rr, cc = box
    mask = (rr - r) ** 2 + (cc - c) ** 2 <= radius**2
    img[win][mask] = color


def _square(img: np.ndarray, r: float, c: float, half: float, color) -> None:
    box = _bbox(img, r, c, half)
    if box is None:
        return
    win, rr, cc = box
    mask = (np.abs(rr - r) <= half) & (np.abs(cc - c) <= half)
    img[win][mask] = color


def _ring(img: np.ndarray, r: float, c: float, radius: float, width: float, color, *, alpha: float) -> None:
    box = _bbox(img, r, c, radius + width)
    if box is None:
        return
    win, rr, cc = box
    d = np.sqrt((rr - r) ** 2 + (cc - c) ** 2)
    mask = np.abs(d - radius) <= width / 2
    view = img[win]
    view[mask] = (1 - alpha) * view[mask] + alpha * np.asarray(color, dtype=np.float64)
