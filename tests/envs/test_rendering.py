"""``daim_torchrl.envs.rendering``: frame shape, colours at agent pixels, ore stages, rollouts, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from daim_torchrl import keys
from daim_torchrl.envs import make_env
from daim_torchrl.envs.rendering import (
    CLASS_COLORS,
    draw_frame,
    render_rollout,
    render_state,
    world_to_pixel,
)


def _pixel(env, xy, size):
    row, col = world_to_pixel(np.asarray(xy), world_size=env.config.world_size, size=size)
    return int(np.floor(row)), int(np.floor(col))


def test_frame_shape_and_dtype(preset):
    env = make_env(preset, num_envs=3, seed=0)
    env.reset()
    for size in (32, 200):
        frame = env.render(2, size=size)
        assert frame.shape == (size, size, 3)
        assert frame.dtype == np.uint8
    assert render_state(env, 0).shape == (400, 400, 3)
    assert not np.all(frame == frame[0, 0])  # something is drawn


def test_agent_has_its_class_colour_at_its_pixel(preset, override_td):
    env = make_env(preset, num_envs=2, seed=0)
    S = env.team_size
    position = torch.full((2, S, 2), 50.0)
    spots = torch.tensor([[15.0, 80.0], [80.0, 85.0], [85.0, 15.0]])  # far from the ores near the centre
    position[1, :3] = spots
    env.reset(override_td(env, {keys.AGENT_POSITION: position}))
    size = 300
    frame = env.render(1, size=size)
    for slot in range(3):
        cls = int(env.state["class"][1, slot])
        r, c = _pixel(env, spots[slot].numpy(), size)
        assert tuple(frame[r, c]) == CLASS_COLORS[cls]
    assert len({CLASS_COLORS[c] for c in range(3)}) == 3
    # Row 0 has no agent at those spots: background there.
    r, c = _pixel(env, spots[0].numpy(), size)
    assert tuple(env.render(0, size=size)[r, c]) != CLASS_COLORS[int(env.state["class"][1, 0])]


def test_agent_pixel_is_in_the_right_place_with_y_up():
    env = make_env("cooperative_mining", seed=0)
    env.reset()
    row, col = world_to_pixel(np.array([[0.0, 0.0], [100.0, 100.0]]), world_size=100.0, size=400)
    assert row.tolist() == [400.0, 0.0] and col.tolist() == [0.0, 400.0]


def test_ore_stages_look_different(preset, override_td):
    env = make_env(preset, num_envs=1, seed=0, spawn_radius=0.0)
    K, ns = env.num_ores, env.config.num_stages
    size = 400
    patches = {}
    for stage in (0, 1, ns):
        env.reset(override_td(env, {keys.ORE_STAGE: torch.full((1, K), stage)}))
        frame = env.render(0, size=size)
        r, c = _pixel(env, env.state["ore_position"][0, 0].numpy(), size)
        patches[stage] = frame[r - 10 : r + 11, c - 10 : c + 11].astype(int)
        centre = tuple(frame[r, c])
        patches[stage, "centre"] = centre
    assert patches[0, "centre"] != patches[ns, "centre"]  # refined differs at the very centre
    assert np.abs(patches[0] - patches[1]).sum() > 0
    assert np.abs(patches[1] - patches[ns]).sum() > 0
    assert np.abs(patches[0] - patches[ns]).sum() > 1000  # clearly, not by a pixel


def test_render_rollout_frames(preset):
    env = make_env(preset, num_envs=2, seed=1)
    still = TensorDictModule(
        lambda obs: torch.zeros(*obs.shape[:-1], 3), in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION]
    )
    td = env.rollout(6, still, break_when_any_done=False)
    frames = render_rollout(env, td, index=1, size=64)
    assert frames.shape == (6, 64, 64, 3) and frames.dtype == np.uint8
    # The last frame is the env's current state (no agent fired, so no outlines).
    np.testing.assert_array_equal(frames[-1], env.render(1, size=64))
    with_initial = render_rollout(env, td, index=1, size=64, include_initial=True)
    assert with_initial.shape == (7, 64, 64, 3)
    np.testing.assert_array_equal(with_initial[1:], frames)
    single = render_rollout(env.config, td[1], size=64)  # a (T,) rollout of one team, config instead of env
    np.testing.assert_array_equal(single, frames)


def test_render_rollout_marks_firing_agents():
    env = make_env("cooperative_mining", num_envs=1, seed=0)
    env.reset()
    td = env.rollout(1, break_when_any_done=False)
    fired = td.clone()
    fired.set(keys.ACTION, torch.ones_like(td.get(keys.ACTION)))
    idle = td.clone()
    idle.set(keys.ACTION, -torch.ones_like(td.get(keys.ACTION)))
    a, b = render_rollout(env, fired)[0], render_rollout(env, idle)[0]
    assert (a != b).any()
    assert (a == 0).all(-1).sum() > (b == 0).all(-1).sum()  # black outlines around firing agents


def test_bad_index_raises():
    env = make_env("common_interest_mining", num_envs=2, seed=0)
    td = env.rollout(2)
    for bad in (2, -1, 10):
        with pytest.raises(IndexError, match="index"):
            render_state(env, bad)
        with pytest.raises(IndexError, match="index"):
            env.render(bad)
        with pytest.raises(IndexError, match="index"):
            render_rollout(env, td, index=bad)
    with pytest.raises(TypeError, match="index"):
        render_state(env, 0.5)
    with pytest.raises(IndexError, match="index"):
        render_rollout(env, td[0], index=1)
    with pytest.raises(ValueError, match="size"):
        render_state(env, 0, size=4)


def test_bad_state_arrays_raise():
    env = make_env("cooperative_mining", seed=0)
    st = env.state
    args = dict(
        agent_position=st["position"][0].numpy(),
        agent_class=st["class"][0].numpy(),
        ore_position=st["ore_position"][0].numpy(),
        ore_kind=st["ore_kind"][0].numpy(),
        ore_stage=st["ore_stage"][0].numpy(),
        config=env.config,
    )
    assert draw_frame(**args, size=32).shape == (32, 32, 3)
    with pytest.raises(ValueError, match="agent_class"):
        draw_frame(**{**args, "agent_class": np.full_like(args["agent_class"], 3)})
    with pytest.raises(ValueError, match="ore_kind"):
        draw_frame(**{**args, "ore_kind": np.full_like(args["ore_kind"], 1)})


def test_crop_zooms_in():
    env = make_env("cooperative_mining", seed=0)
    env.reset()
    whole = render_state(env, 0, size=100)
    zoomed = render_state(env, 0, size=100, crop=50.0)
    coloured = lambda f: (f != f[0, 0]).any(-1).sum()  # noqa: E731
    assert coloured(zoomed) > coloured(whole)


@pytest.mark.gpu
def test_renders_from_a_cuda_env():
    env = make_env("common_interest_mining", num_envs=2, device="cuda", seed=0)
    td = env.rollout(3)
    frame = env.render(1)
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    frames = render_rollout(env, td, index=1)
    assert frames.shape == (3, 400, 400, 3)
    np.testing.assert_array_equal(frames[-1], frame)
