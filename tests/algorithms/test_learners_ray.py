"""IM's, MERL's and MRL's learners in Ray actors (issue 14) on a local 2-CPU cluster started and stopped here
(loopback): the same tiny runs as in this process, metric for metric; a learner actor killed mid-run is restarted
from the driver's state and the run ends as it would have; a checkpoint taken under Ray resumes under either
backend; the recipes' ``backend=ray``."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDictBase
from test_contract import TINY

from daim_torchrl.algorithms import ALGORITHMS, load_checkpoint, save_checkpoint
from daim_torchrl.buffers import buffer_state_dict
from daim_torchrl.config import apply_overrides, merge
from daim_torchrl.learners import LearnerGroup

ray = pytest.importorskip("ray")
from test_daim_ray import metric_rows, recipe_config  # noqa: E402

from daim_torchrl.algorithms.learners_ray import RayLearners  # noqa: E402

pytestmark = pytest.mark.slow

#: MERL's learners step from the second generation on (the tiny config's 0.01 steps per frame would wait longer).
MERL = {"grad_steps_per_frame": 0.05}
#: A buffer smaller than a generation's rows: the driver sends only the rows that survive (``ray_actors.last_rows``).
MERL_SMALL = {**MERL, "burn_in": 32, "replay": {"capacity": 100}}
CASES = {"im": ("im", {}), "merl": ("merl", MERL), "merl_overwritten": ("merl", MERL_SMALL), "mrl": ("mrl", {})}
LEARNERS = {"im": 3, "merl": 3, "mrl": 6}  # the tiny configs: one per class; MRL 2 species x 3 classes


def make(name: str, extra: dict | None = None, seed: int = 0):
    """The algorithm with its learners updated one after another, each by its own ``update()``: what the Ray
    actors run (a local run batches them in one stack, equal up to float rounding, tests/learners)."""
    algo_cls, config_cls = ALGORITHMS[name]
    algo = algo_cls(apply_overrides(config_cls(), merge(TINY[name], extra or {}, {"seed": seed})))
    algo.learner_group = LearnerGroup(batched=False)
    return algo


def attach(algo, name: str) -> RayLearners:
    with pytest.warns(UserWarning, match=f"{LEARNERS[name]} learners on a Ray cluster of 2 CPUs: 2 actors"):
        return RayLearners.attach(algo)


def steady(metrics: dict) -> dict:
    """Without wall-clock timings; NaN compared as a string."""
    return {k: ("nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()
            if not k.startswith("time/")}


@pytest.mark.parametrize("case", sorted(CASES))
def test_ray_learners_give_the_local_run(cluster, case):
    name, extra = CASES[case]
    local = make(name, extra)
    expected = [steady(local.step()) for _ in range(3)]
    remote = make(name, extra)
    runner = attach(remote, name)
    got = [steady(remote.step()) for _ in range(3)]
    assert got == expected
    if name != "mrl":  # the learners did update (in their actors); MRL's updates log no loss
        loss = {"im": "/loss_objective", "merl": "/loss_value"}[name]
        assert sum(k.endswith(loss) for k in got[-1]) == 3
    assert runner.bytes_by["sent/update"] > 0 and runner.bytes_by["received/update"] > 0
    if name == "merl":  # each actor's copy of its class's buffer holds the driver's rows, cursor and generator
        for key, proxy in enumerate(runner.proxies):
            proxy.update(remote.buffers[key], 1)  # the pending rows go with an update
            proxy.wait()
            # all but TorchRL's sampling counters (only the actor's copy samples; they choose no rows)
            counters = ("_sample_calls", "_sampled_items")
            there, here = runner.snapshot(key)["buffer"], buffer_state_dict(remote.buffers[key])
            assert same({k: v for k, v in there.items() if k not in counters},
                        {k: v for k, v in here.items() if k not in counters})
            assert there["_sample_calls"] > 0 == here["_sample_calls"]
    runner.close()


def same(a, b) -> bool:
    """Nested dicts / lists / tensors / TensorDicts equal, leaf for leaf."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, torch.Tensor | TensorDictBase):
        return a.shape == b.shape and bool((a == b).all())
    return a == b


@pytest.mark.parametrize("name", ["im", "merl"])
def test_a_killed_learner_actor_is_restarted_and_the_run_ends_as_it_would(cluster, name):
    """Actor 0 is killed between steps and with an update in flight; each time it is rebuilt from the driver's
    state (for MERL with its replay buffer) plus the messages since, and the metrics are unchanged."""
    extra = CASES[name][1]
    local = make(name, extra)
    expected = [steady(local.step()) for _ in range(5)]
    remote = make(name, extra)
    runner = attach(remote, name)
    notes = []
    runner.notify = notes.append
    request, kills = runner.request, []

    def kill_in_flight(key, method, *args, log):
        message = request(key, method, *args, log=log)
        if method == "update" and remote.iteration == 3 and runner.worker_of[key] == 0 and len(kills) == 1:
            kills.append("in flight")
            ray.kill(runner.workers[0])
        return message

    runner.request = kill_in_flight
    got = []
    with pytest.warns(UserWarning, match="learner actor 0 died"):
        for i in range(5):
            if i == 2:  # MERL's actors start with the first update, in step 1
                kills.append("between")
                ray.kill(runner.workers[0])
            got.append(steady(remote.step()))
    assert kills == ["between", "in flight"] and runner.restarts == 2
    assert sum(note.startswith("warning: learner actor 0 died") for note in notes) == 2
    assert got == expected
    runner.close()


@pytest.mark.parametrize("name", ["im", "merl"])
def test_a_checkpoint_under_ray_resumes_locally_and_under_ray(cluster, tmp_path, name):
    extra = CASES[name][1]
    whole = make(name, extra)
    expected = [steady(whole.step()) for _ in range(4)]
    first = make(name, extra)
    runner = attach(first, name)
    for _ in range(2):
        first.step()
    save_checkpoint(tmp_path / "checkpoint.pt", first)  # pulls the learners' states from the actors
    runner.close()
    here = make(name, extra)
    load_checkpoint(tmp_path / "checkpoint.pt", here)
    assert [steady(here.step()) for _ in range(2)] == expected[2:]
    there = make(name, extra)
    load_checkpoint(tmp_path / "checkpoint.pt", there)
    runner = attach(there, name)
    assert [steady(there.step()) for _ in range(2)] == expected[2:]
    runner.close()


def test_the_im_recipe_under_backend_ray_writes_the_local_metrics(cluster, tmp_path, monkeypatch):
    import csv

    from daim_torchrl.recipe import run_recipe

    # The local run's learners one after another, as in the actors (batched, they agree up to float rounding).
    monkeypatch.setattr(LearnerGroup, "stack_of", staticmethod(lambda learners: (None, "the Ray actors' order (test)")))

    here = run_recipe("im", recipe_config(tmp_path / "local", "im"))
    with pytest.warns(UserWarning, match="2 actors"):
        there = run_recipe("im", recipe_config(tmp_path / "ray", "im", backend="ray"))
    assert metric_rows(there) == metric_rows(here) and len(metric_rows(here)) == 6  # 3 iterations, 1 generation each
    with (there / "metrics.csv").open(newline="") as fh:
        sent = [float(r["distributed/bytes_sent"]) for r in csv.DictReader(fh) if r["kind"] == "iteration"]
    assert len(sent) == 3 and all(b > 0 for b in sent)
    assert "backend=ray: 3 learners in 2 Ray actors" in (there / "log.txt").read_text()
