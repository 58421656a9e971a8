"""DA-IM's islands in Ray actors (issue 14) on a local 2-CPU cluster started and stopped here (loopback): the same
tiny run as in this process, metric for metric; an island actor killed mid-run is restarted from the driver's
state and the run ends as it would have; a checkpoint taken under Ray resumes under either backend."""

from __future__ import annotations

import math

import pytest
import torch
from test_contract import TINY

from daim_torchrl.algorithms import ALGORITHMS, load_checkpoint, save_checkpoint
from daim_torchrl.config import ConfigError, apply_overrides, merge

ray = pytest.importorskip("ray")
from daim_torchrl.algorithms.daim_ray import RayIslands  # noqa: E402

pytestmark = pytest.mark.slow

#: The learners' team (``laptop_learners``' structure) at tiny sizes: the driver trains theta^pg between steps.
LEARNERS = {"learners_team": {"episodes": 2, "updates": 2},
            "island": {"reward": {"transition_bonus": 10.0}}}


def make(extra: dict | None = None, seed: int = 0):
    algo_cls, config_cls = ALGORITHMS["daim"]
    return algo_cls(apply_overrides(config_cls(), merge(TINY["daim"], extra or {}, {"seed": seed})))


def attach(algo):
    with pytest.warns(UserWarning, match="3 islands on a Ray cluster of 2 CPUs: 2 actors"):
        return RayIslands.attach(algo)


def steady(metrics: dict) -> dict:
    """Without wall-clock timings and the Ray-only counters; NaN (an undefined EAV) compared as a string."""
    return {k: ("nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()
            if not k.startswith(("time/", "distributed/"))}


#: Buffers smaller than an iteration's experience: the driver sends only the rows that survive (``ray_actors.last_rows``).
OVERWRITTEN = {"replay": {"capacity": 150, "episode_capacity": 3}}


#: Algorithm 2's line 9 read literally: the islands step in their actors while the driver runs the mainland.
PARALLEL = {"schedule": "parallel", "generations": 2}


@pytest.mark.parametrize("extra", [{}, LEARNERS, OVERWRITTEN, PARALLEL], ids=["daim", "learners", "overwritten", "parallel"])
def test_ray_islands_give_the_local_run(cluster, extra):
    local = make(extra)
    expected = [steady(local.step()) for _ in range(4)]
    remote = make(extra)
    runner = attach(remote)
    got = [remote.step() for _ in range(4)]
    assert [steady(m) for m in got] == expected
    assert any(k.startswith("island/") for k in expected[-1])  # the islands stepped and reported
    assert all(m["distributed/bytes_sent"] > 0 for m in got)  # (parallel: nothing comes back in line 7's iteration)
    assert all(m["distributed/bytes_received"] > 0 for m in got[1:])
    assert remote.frames == local.frames and len(remote.lineage) == len(local.lineage)
    # The same phylogeny; under schedule="parallel" the islands' rows are recorded after the mainland's of the
    # iteration (here: before), so rows are compared by uid.
    for lineage in (remote.lineage, local.lineage):
        lineage.order = torch.argsort(lineage["uid"])
    for field in ("uid", "parent_uid", "cls", "generation", "origin"):
        assert torch.equal(remote.lineage[field][remote.lineage.order], local.lineage[field][local.lineage.order]), field
    runner.close()


def test_a_killed_island_actor_is_restarted_and_the_run_ends_as_it_would(cluster, tmp_path):
    """Actor 0 is killed twice: between messages (a generation hook, mid-iteration) and with its step in flight;
    each time it is rebuilt from the driver's state plus the messages since, and the metrics are unchanged."""
    local = make()
    expected = [steady(local.step()) for _ in range(5)]
    remote = make()
    runner = attach(remote)
    notes = []
    runner.notify = notes.append  # the recipe's run log
    kills = []

    def kill_in_iteration_two(algo, metrics):
        if algo.iteration == 1 and not kills:
            kills.append("between")
            ray.kill(runner.workers[0])

    remote.on_generation(kill_in_iteration_two)
    request = runner.request

    def kill_in_flight(cls, method, *args, log):
        message = request(cls, method, *args, log=log)
        if method == "step" and remote.iteration == 3 and len(kills) == 1:
            kills.append("in flight")
            ray.kill(runner.workers[runner.worker_of[cls]])
        return message

    runner.request = kill_in_flight
    got = []
    with pytest.warns(UserWarning, match="island actor 0 died"):
        for _ in range(5):
            got.append(remote.step())
    assert kills == ["between", "in flight"] and runner.restarts == 2
    assert sum(note.startswith("warning: island actor 0 died") for note in notes) == 2
    assert got[-1]["distributed/restarts"] == 2.0
    assert [steady(m) for m in got] == expected
    runner.close()


def test_a_checkpoint_under_ray_resumes_locally_and_under_ray(cluster, tmp_path):
    whole = make()
    expected = [steady(whole.step()) for _ in range(4)]
    first = make()
    runner = attach(first)
    for _ in range(2):
        first.step()
    save_checkpoint(tmp_path / "checkpoint.pt", first)  # pulls the islands' states from the actors
    runner.close()
    here = make()
    load_checkpoint(tmp_path / "checkpoint.pt", here)
    assert [steady(here.step()) for _ in range(2)] == expected[2:]
    there = make()
    load_checkpoint(tmp_path / "checkpoint.pt", there)
    runner = attach(there)
    assert [steady(there.step()) for _ in range(2)] == expected[2:]
    runner.close()


def test_island_batching_is_refused_under_ray(cluster):
    algo = make({"island_batching": True})
    with pytest.raises(ConfigError, match="backend: backend=ray runs every island in its own actor"):
        RayIslands.attach(algo)


def recipe_config(out_dir, algorithm: str = "daim", **run) -> dict:
    return merge(TINY[algorithm], {"name": "r", "out_dir": str(out_dir), "max_iterations": 3, "progress": False,
                                   "plots": False, "logger": "none", "eval_every": 0, **run})


def metric_rows(run_dir) -> list[dict]:
    """metrics.csv's rows without wall-clock timings and the Ray-only counters."""
    import csv

    with (run_dir / "metrics.csv").open(newline="") as fh:
        return [{k: v for k, v in row.items() if not k.startswith(("time/", "distributed/"))}
                for row in csv.DictReader(fh)]


def test_the_recipe_under_backend_ray_writes_the_local_metrics(cluster, tmp_path):
    from daim_torchrl.recipe import run_recipe

    here = run_recipe("daim", recipe_config(tmp_path / "local"))
    with pytest.warns(UserWarning, match="2 actors"):
        there = run_recipe("daim", recipe_config(tmp_path / "ray", backend="ray"))
    assert metric_rows(there) == metric_rows(here) and len(metric_rows(here)) == 6  # 3 iterations, 1 generation each
    log = (there / "log.txt").read_text()
    assert "backend=ray: 3 islands in 2 Ray actors" in log and "warning: 3 islands on a Ray cluster of 2 CPUs" in log


def test_backend_ray_is_refused_before_any_work_where_it_has_nothing_to_distribute(tmp_path):
    from daim_torchrl.recipe import run_recipe

    with pytest.raises(ConfigError, match="backend: backend=ray runs DA-IM's islands and the baselines' learners in "
                                          "Ray actors; the ccea recipe has neither"):
        run_recipe("ccea", {"out_dir": str(tmp_path), "backend": "ray"})
    with pytest.raises(ConfigError, match="backend: expected one of 'local', 'ray', got 'mpi'"):
        run_recipe("daim", recipe_config(tmp_path, backend="mpi"))
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("sizes", [[3, 4], [5, 9, 2], [40, 1], [2, 2, 2]])
def test_the_last_capacity_rows_after_a_cursor_skip_equal_writing_every_row(sizes):
    """Against the obvious reference, every chunk extended in turn: same rows, cursor and length."""
    import torch
    from tensordict import TensorDict

    from daim_torchrl.buffers import make_buffer
    from daim_torchrl.ray_actors import last_rows, skip_rows

    capacity, start = 7, 3
    chunks, k = [], 0
    for n in sizes:
        chunks.append(TensorDict({"x": torch.arange(k, k + n, dtype=torch.float32)}, batch_size=[n]))
        k += n
    reference, fast = make_buffer(capacity, 2, "cpu", 0), make_buffer(capacity, 2, "cpu", 0)
    for buffer in (reference, fast):  # a partly filled buffer, cursor mid-way
        buffer.extend(TensorDict({"x": -torch.arange(1.0, start + 1)}, batch_size=[start]))
    for chunk in chunks:
        reference.extend(chunk)
    kept, skip = last_rows(chunks, capacity)
    assert skip == max(0, k - capacity) and sum(c.batch_size[0] for c in kept) == min(k, capacity)
    skip_rows(fast, skip)
    for chunk in kept:
        fast.extend(chunk)
    assert len(fast) == len(reference) and fast._writer._cursor == reference._writer._cursor
    assert torch.equal(fast[: len(fast)]["x"], reference[: len(reference)]["x"])
