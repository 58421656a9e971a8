"""The scripts of examples/ run, at tiny budgets, and give what they say they give (README "Examples",
docs/examples.md). Each is imported by path, as a user runs it, and its ``main`` called with small sizes."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ("daim_from_python", "mining_ppo", "mainland_custom_module")


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def acts_in_range(policy: torch.nn.Module, obs_dim: int) -> bool:
    """The policy maps a batch of observations to actions of shape (..., 3) in [-1, 1]."""
    with torch.no_grad():
        action = policy(torch.randn(5, obs_dim, generator=torch.Generator().manual_seed(0)))
    return action.shape == (5, 3) and bool(torch.isfinite(action).all()) and float(action.abs().max()) <= 1.0


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_is_documented_and_runnable_as_a_script(name):
    text = (ROOT / "examples" / f"{name}.py").read_text()
    assert 'if __name__ == "__main__":\n    main()' in text
    for page in ("README.md", "docs/examples.md"):
        assert f"python examples/{name}.py" in (ROOT / page).read_text(), page


def test_daim_from_python(tmp_path):
    island = {"num_updates": 3, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
              "explore": {"rollouts": 2, "random_frames": 200}}
    tiny = {"mainland": {"population_size": 6, "num_elites": 2}, "generations": 2, "island": island,
            "learners_team": {"episodes": 2}, "replay": {"capacity": 2000, "episode_capacity": 64},
            "eav_states": 16}
    out = load("daim_from_python").main(3_000, eval_episodes=4, out_dir=tmp_path, **tiny)
    history, rows = out["history"], out["rows"]
    assert len(history) >= 2
    assert all(math.isfinite(v) for metrics in history for v in metrics.values())
    assert all(0.0 <= metrics["mainland/best_phi"] <= 1.0 for metrics in history)
    # metrics.csv holds the same iterations as the in-memory history, in the out_dir given
    assert (tmp_path / "metrics.csv").is_file()
    assert [row["kind"] for row in rows] == ["iteration"] * len(history)
    assert [row["frames"] for row in rows] == [metrics["frames"] for metrics in history]
    logged = [row["mainland/best_phi"] for row in rows]
    assert logged == pytest.approx([metrics["mainland/best_phi"] for metrics in history])
    assert out["elite_phi"].shape == (2,) and 0.0 <= out["champion_phi"] <= 1.0
    classes, policies = out["best_team"]
    assert len(classes) == len(policies) == 12 and set(classes) <= {0, 1, 2}
    assert all(acts_in_range(policy.module, 24) for policy in policies)


def test_mining_ppo():
    out = load("mining_ppo").main(2, num_envs=4, epochs=2, minibatch_size=100)
    assert len(out["loss"]) == len(out["reward"]) == len(out["return"]) == len(out["phi"]) == 2
    assert all(math.isfinite(v) for key in ("loss", "reward", "return") for v in out[key])
    assert all(0.0 <= v <= 1.0 for v in out["phi"])
    if max(out["phi"]) < 1.0:  # no team ended early: each batch is one 50-step episode per team
        assert out["return"] == pytest.approx([50 * r for r in out["reward"]], rel=1e-4)
    assert out["weight_change"] > 0.0  # the PPO updates reached the collector's policy


def test_mainland_custom_module():
    example = load("mainland_custom_module")
    out = example.main(4, population_size=8, eval_episodes=4)
    assert len(out["best_phi"]) == len(out["mean_phi"]) == 4
    assert all(0.0 <= m <= b <= 1.0 for m, b in zip(out["mean_phi"], out["best_phi"], strict=True))
    assert 0.0 <= out["champion_phi"] <= 1.0
    classes, modules = out["champion"]
    assert len(classes) == len(modules) == 12
    assert all(type(m) is example.MyPolicy and acts_in_range(m, 24) for m in modules)
