"""One learner reward (learner_reward.learner_reward) for DA-IM and every shaped baseline, and the warnings around it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.algorithms import ALGORITHMS
from daim_torchrl.compare import METHODS
from daim_torchrl.config import apply_overrides, merge
from daim_torchrl.diagnostics import actable_kinds
from daim_torchrl.learner_reward import LearnerReward, RewardConfig, learner_reward
from daim_torchrl.recipe import run_recipe

ROOT = Path(__file__).resolve().parents[1]
SMALL = {
    "daim": {"mainland": {"population_size": 6, "num_elites": 2}, "learners_team": {"episodes": 2, "updates": 1},
             "island": {"num_updates": 1, "es_steps": 1, "es": {"num_perturbations": 2}, "behavior": {"epochs": 1},
                        "product_episodes": 1, "explore": {"rollouts": 2}}, "replay": {"capacity": 2000, "episode_capacity": 64}},
    "merl": {"mainland": {"population_size": 4, "num_elites": 2}, "episodes_per_team": 1, "learner_rollouts": 2},
    "im": {"mainland": {"population_size": 6, "num_elites": 2}, "island_rollouts": 2, "migrants": 2},
    "learners_team": {"episodes": 2},
    "mrl": {"islands": 2, "episodes_per_island": 2, "species_per_class": 2},
}


def build(method: str):
    m = METHODS[method]
    algo_cls, config_cls = ALGORITHMS[m.algorithm]
    return algo_cls(apply_overrides(config_cls(), merge(m.overrides, SMALL[m.algorithm])))


def class_rewards(algo) -> list:
    """Per class, the function the method's learners are trained on."""
    if hasattr(algo, "islands"):
        return [island.reward_fn for island in algo.islands]
    if hasattr(algo, "rewards"):  # the learners' team; MRL (per class, every species of it)
        return list(algo.rewards)
    return [algo.reward(c) for c in range(algo.env.config.num_classes)]


def test_daim_and_the_shaped_baselines_train_on_one_learner_reward():
    """daim, merl_shaped, im_shaped, mrl_shaped (on r_d: team_weight 0) and learners_team: every class's learner reward equals island.learner_reward
    with daim's settings on the same replay rows (a method that computed its own would differ: the rows hold ore
    transitions and firing states); the baselines' are island.LearnerReward objects, unscaled."""
    daim = build("daim")
    daim.step()
    rows = [daim.buffers[c].sample() for c in range(3)]
    assert all(float(r.get(keys.NEXT_TRANSITIONS).abs().sum()) >= 0 for r in rows)
    reference = RewardConfig(fire_bonus=0.5, transition_bonus=10.0)
    actable = actable_kinds(daim.env.rules)
    expected = [learner_reward(r, c, reference, actable) for c, r in enumerate(rows)]
    # the rows must tell the terms apart: the firing term moves the reward off r_d somewhere
    assert any(not torch.equal(e, r.get(keys.NEXT_AGENT_REWARD)) for e, r in zip(expected, rows, strict=True))
    for method in ("daim", "merl_shaped", "im_shaped", "mrl_shaped", "learners_team"):
        algo = daim if method == "daim" else build(method)
        rewards = class_rewards(algo)
        for c, (fn, batch, want) in enumerate(zip(rewards, rows, expected, strict=True)):
            assert torch.equal(fn(batch), want), (method, c)
            if method != "daim":
                assert isinstance(fn, LearnerReward) and fn.scale == 1.0, method


def test_a_shaped_method_without_the_bonus_is_warned_about(tmp_path):
    script = [sys.executable, str(ROOT / "recipes" / "compare.py"), f"out_dir={tmp_path}", "methods=merl_shaped",
              "variant=merl0_shaped:merl_shaped:reward.transition_bonus=0", "problems=cim_c3", "seeds=0", "dry_run=true"]
    done = subprocess.run(script, capture_output=True, text=True, timeout=300, check=True)
    warnings = [line for line in done.stderr.splitlines() if line.startswith("warning:")]
    assert warnings == ["warning: method merl0_shaped is named shaped but its learner reward is not daim's: "
                        f"transition_bonus=0 (daim's {METHODS['daim'].overrides['island']['reward']['transition_bonus']:g})"]
    quiet = subprocess.run([*script[:4], *script[5:]], capture_output=True,
                           text=True, timeout=300, check=True)
    assert "warning:" not in quiet.stderr  # merl_shaped itself is on daim's reward


def test_a_budget_that_cannot_finish_the_first_iteration_is_said_at_start(tmp_path):
    """The paper preset at 3 M frames is the mainland alone (5 M frames before its islands step); a small run of
    the same shape says so in its log, with the frames it needs."""
    run_dir = run_recipe("daim", merge(SMALL["daim"], {"name": "p", "out_dir": str(tmp_path), "generations": 20,
                                                       "max_frames": 900, "progress": False, "plots": False,
                                                       "logger": "none", "eval_every": 0}))
    log = (run_dir / "log.txt").read_text()
    assert ("warning: max_frames=900 ends inside this iteration, which needs at least 8,000 frames (20 generations "
            "before its islands step): no island will run; give max_frames >= 8,000 or fewer generations") in log
    quiet = run_recipe("daim", merge(SMALL["daim"], {"name": "q", "out_dir": str(tmp_path), "generations": 1,
                                                     "max_frames": 900, "progress": False, "plots": False,
                                                     "logger": "none", "eval_every": 0}))
    assert "ends inside this iteration" not in (quiet / "log.txt").read_text()


def test_run_from_python_says_it_too(tmp_path):
    """``algorithms.run`` outside the recipe says the same line through the algorithm's ``notify`` (a UserWarning
    by default)."""
    import pytest

    from daim_torchrl.algorithms import DAIM, run
    from daim_torchrl.recipe import parse

    _, cfg, _ = parse("daim", merge(SMALL["daim"], {"generations": 20}))
    algo = DAIM(cfg)
    with pytest.warns(UserWarning, match=r"max_frames=900 ends inside this iteration, which needs at least 8,000"):
        run(algo, max_frames=900, progress=False)


def test_the_range_firing_term_pays_only_where_firing_counts():
    """``range_fire_bonus * in_range * clip(a_fire)`` on hand-made rows: nothing out of range, the fire output
    clipped to [-1, 1], added to r_d and the other terms."""
    n = 4
    obs = torch.zeros(n, 4 * (3 + 3))  # no ore in view: the in-view term pays nothing
    batch = TensorDict({
        keys.OBSERVATION: obs,
        keys.ACTION: torch.tensor([[0.0, 0.0, 0.5], [0.0, 0.0, 3.0], [0.0, 0.0, -2.0], [0.0, 0.0, 1.0]]),
        keys.NEXT_AGENT_REWARD: torch.tensor([[0.1], [0.2], [0.3], [0.4]]),
        keys.NEXT_IN_RANGE: torch.tensor([[1.0], [1.0], [1.0], [0.0]]),
        keys.NEXT_TRANSITIONS: torch.tensor([[0.0], [1.0], [0.0], [0.0]]),
    }, batch_size=[n])
    actable = torch.ones(3, 3, dtype=torch.bool)
    got = learner_reward(batch, 0, RewardConfig(fire_bonus=5.0, range_fire_bonus=2.0, transition_bonus=10.0), actable)
    assert torch.allclose(got, torch.tensor([[0.1 + 1.0], [0.2 + 2.0 + 10.0], [0.3 - 2.0], [0.4]]))
    off = learner_reward(batch, 0, RewardConfig(), actable)
    assert torch.equal(off, batch.get(keys.NEXT_AGENT_REWARD))
    assert RewardConfig(range_fire_bonus=1.0).shaped and not RewardConfig().shaped


def test_replay_rows_carry_where_firing_counts():
    """DA-IM's replay rows hold ``("next", "agents", "in_range")`` (N, 1), 0 or 1, for the range firing term."""
    daim = build("daim")
    daim.step()
    for c in range(3):
        rows = daim.buffers[c].sample()
        flag = rows.get(keys.NEXT_IN_RANGE)
        assert flag.shape == rows.get(keys.NEXT_AGENT_REWARD).shape
        assert bool(((flag == 0) | (flag == 1)).all())
