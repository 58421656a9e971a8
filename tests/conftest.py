"""Shared fixtures for the daim-torchrl test suite.

* Tests marked ``@pytest.mark.gpu`` are skipped when ``torch.cuda.is_available()`` is False.
* torch runs one intra-op thread per test process (see below).
* ``preset`` parametrizes a test over both registered mining problems.
* ``override_td``, ``action_sequence``, ``fire_policy`` and ``CENTRED`` build the small pieces most env tests
  need: a sparse reset-override TensorDict with the right nested batch sizes, a seeded random action sequence,
  a scripted "stand still and fire" policy, and config overrides that put every agent and every ore on the
  world centre (so that the fire policy refines every ore in ``num_stages`` steps).
* ``cluster``: a local 2-CPU Ray cluster on loopback for one test module (here, not in a conftest.py of a test
  folder: ``--doctest-modules`` imports every conftest.py as the module ``conftest``, and two of them collide).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from daim_torchrl import keys

PRESETS = ("cooperative_mining", "common_interest_mining")

# One intra-op thread per test process: the suite runs under pytest-xdist with one worker per core, and
# OpenMP threads that outnumber the cores spin against each other (measured: 20-50x slower kernels).
torch.set_num_threads(1)

#: Config overrides putting all agents and all ores on the world centre.
CENTRED: dict = {"spawn_radius": 0.0, "ore_distance_range": (0.0, 0.0)}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if torch.cuda.is_available():
        return
    skip_gpu = pytest.mark.skip(reason="needs a CUDA device (torch.cuda.is_available() is False)")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip_gpu)


@pytest.fixture(params=PRESETS, ids=["cm", "cim"])
def preset(request: pytest.FixtureRequest) -> str:
    """Registry name of each mining problem in turn."""
    return request.param


@pytest.fixture
def centred() -> dict:
    """Config overrides that put every agent and every ore on the world centre (a copy of ``CENTRED``)."""
    return dict(CENTRED)


@pytest.fixture
def override_td() -> Callable[..., TensorDict]:
    """``override_td(env, {key: tensor, ...}, reset=None)``: a sparse reset TensorDict for ``env``.

    Agent keys get nested batch size ``(B, S)``, ore keys ``(B, K)``, team keys ``(B,)``; ``reset`` (a bool
    sequence of length B) becomes the root ``"_reset"`` of shape ``(B, 1)``.
    """

    def build(env, entries: Mapping | None = None, reset=None) -> TensorDict:
        B = env.batch_size[0]
        nested = {
            keys.AGENTS: (B, env.team_size),
            keys.ORES: (B, env.num_ores),
            keys.TEAM: (B,),
        }
        td = TensorDict({}, batch_size=env.batch_size, device=env.device)
        for key, value in (entries or {}).items():
            if isinstance(key, tuple):
                if key[0] not in td.keys():
                    td.set(key[0], TensorDict({}, batch_size=nested[key[0]], device=env.device))
            td.set(key, torch.as_tensor(value, device=env.device))
        if reset is not None:
            td.set(keys.RESET, torch.as_tensor(reset, dtype=torch.bool, device=env.device).reshape(B, 1))
        return td

    return build


@pytest.fixture
def action_sequence() -> Callable[..., torch.Tensor]:
    """``action_sequence(env, steps, seed)``: (steps, B, S, 3) float32 uniform in [-1, 1], seeded."""

    def build(env, steps: int, seed: int = 0) -> torch.Tensor:
        gen = torch.Generator().manual_seed(seed)
        shape = (steps, *env.full_action_spec[keys.ACTION].shape)
        return (torch.rand(shape, generator=gen) * 2 - 1).to(env.device)

    return build


class _StandAndFire(torch.nn.Module):
    """Maps observations (B, S, obs_dim) to actions (B, S, 3) = (0, 0, 1): stand still and fire."""

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        action = torch.zeros(*observation.shape[:-1], 3, dtype=torch.float32, device=observation.device)
        action[..., 2] = 1.0
        return action


@pytest.fixture
def fire_policy() -> TensorDictModule:
    """A TensorDictModule writing ``("agents", "action")`` = (0, 0, 1) for every agent."""
    return TensorDictModule(_StandAndFire(), in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION])


@pytest.fixture(autouse=True)
def _threads_restored():
    """torch's thread count back to what it was after each test: ``run_recipe`` sets its ``threads`` (1 by default)
    for the process, and a later test in the same worker would run on them (a wrapped buffer's write of more rows
    than its capacity is order-dependent on 2 threads: tests/test_buffers.py failed after a recipe test)."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


@pytest.fixture
def one_thread():
    """torch on one thread for the test (tests that time-share the 2 cores with a parallel worker)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def rollout_frames(monkeypatch):
    """A list that collects ``result["frames"].sum()`` of every ``evaluate_teams`` call made through any
    ``daim_torchrl`` module that imported it by name (mainland, islands, learners' rollouts)."""
    import sys

    from daim_torchrl import rollout

    counted: list[int] = []
    original = rollout.evaluate_teams

    def counting(*args, **kwargs):
        result = original(*args, **kwargs)
        counted.append(int(result["frames"].sum()))
        return result

    for module in list(sys.modules.values()):
        if getattr(module, "__name__", "").startswith("daim_torchrl") and getattr(module, "evaluate_teams", None) is original:
            monkeypatch.setattr(module, "evaluate_teams", counting)
    return counted


@pytest.fixture(scope="module")
def cluster():
    """A local Ray cluster of 2 CPUs on loopback for one test module, stopped after it."""
    ray = pytest.importorskip("ray")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
    yield
    ray.shutdown()
