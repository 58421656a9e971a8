"""The evaluation protocol (daim_torchrl.evaluation): fresh episodes apart from training, and rliable's statistics."""

from __future__ import annotations

import csv
import math
import types

import numpy as np
import pytest
import torch

from daim_torchrl import keys
from daim_torchrl.algorithms import ALGORITHMS
from daim_torchrl.compare.stats import iqm_and_mean, probability_of_improvement
from daim_torchrl.config import apply_overrides
from daim_torchrl.envs import MiningEnv, make_env
from daim_torchrl.envs.heuristics import HeuristicTeam
from daim_torchrl.evaluation import ChampionEval, evaluate_elites, fresh_env
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.recipe import run_recipe
from daim_torchrl.rollout import evaluate_teams
from daim_torchrl.teams import TeamBatch

EPISODES = 64


def final_phi(td) -> torch.Tensor:
    done = td["next", keys.DONE].squeeze(-1)
    first = done.float().argmax(1, keepdim=True)
    return td["next"][keys.TEAM_FITNESS].squeeze(-1).gather(1, first).squeeze(1)


def fake_run(env: MiningEnv, pools, teams: TeamBatch):
    """What evaluate_elites reads of a run: its env (map), env config and elite teams."""
    return types.SimpleNamespace(env=env, env_config=env.config, elite_teams=lambda: (pools, teams))


def test_a_scripted_team_scores_its_known_score_on_the_evaluation_episodes():
    """The scripted team on the evaluation's fresh episodes scores what it scores on 1,024 other episodes of the
    same problem: the two means differ by less than 4 standard errors of their difference (a false alarm about
    once in 16,000 runs for normal means)."""
    train = make_env("common_interest_mining", num_envs=8, coupling=3, seed=0)
    run = types.SimpleNamespace(env=train, env_config=train.config)
    env = fresh_env(run, EPISODES)
    assert env.layout.keys() == train.layout.keys()
    assert all(torch.equal(torch.as_tensor(env.layout[k]), torch.as_tensor(train.layout[k])) for k in env.layout)
    here = final_phi(env.rollout(50, HeuristicTeam(env.config), break_when_any_done=False))
    reference_env = make_env("common_interest_mining", num_envs=1024, coupling=3, seed=12345)
    reference_env.set_layout(train.layout)
    there = final_phi(reference_env.rollout(50, HeuristicTeam(reference_env.config), break_when_any_done=False))
    se = math.sqrt(here.var().item() / here.numel() + there.var().item() / there.numel())
    assert abs(here.mean().item() - there.mean().item()) < 4 * max(se, 1e-3)
    assert here.mean() >= 0.9  # the scripted team's known level (tests/envs/test_heuristics.py)


def test_a_team_that_solved_one_spawn_by_luck_scores_below_that_on_fresh_episodes():
    """Of 512 random teams, the one with the best single episode: on 64 fresh episodes it scores below 1 and
    below its lucky episode (regression to the mean of a maximum over 512 draws)."""
    env = make_env("common_interest_mining", num_envs=512, coupling=3, seed=1)
    actor = ActorConfig(obs_dim=env.config.obs_dim)
    pools = [PolicyPool(actor, 512, generator=torch.Generator().manual_seed(c)) for c in range(3)]
    for pool in pools:
        pool.init_random(512)
    classes = torch.as_tensor(env.config.default_classes).expand(512, -1).clone()
    teams = TeamBatch(classes, torch.arange(512).unsqueeze(1).expand_as(classes).clone())
    single = evaluate_teams(env, pools, teams)[keys.PHI]
    lucky = int(single.argmax())
    assert single[lucky] > 0
    fresh = evaluate_elites(fake_run(env, pools, teams[lucky : lucky + 1]), episodes=EPISODES)
    assert fresh.shape == (1,) and fresh[0] < 1.0 and fresh[0] < single[lucky]


def test_the_evaluation_leaves_training_untouched(tmp_path):
    """The same run with an evaluation after every iteration and with none: every training metric and the frame
    count agree bit for bit (the evaluation's env, seed and frames are its own)."""
    tiny = {"mainland": {"population_size": 6, "num_elites": 2}, "max_iterations": 4, "progress": False,
            "plots": False, "logger": "none"}
    rows = {}
    for every in (0, 1):
        run_dir = run_recipe("ccea", {**tiny, "name": f"e{every}", "out_dir": str(tmp_path), "eval_every": every})
        with (run_dir / "metrics.csv").open(newline="") as fh:
            got = list(csv.DictReader(fh))
        rows[every] = got
    training = [{k: v for k, v in r.items() if not k.startswith(("time/", "eval/"))} for r in rows[1] if r["kind"] != "eval"]
    assert training == [{k: v for k, v in r.items() if not k.startswith("time/")} for r in rows[0]]
    evals = [r for r in rows[1] if r["kind"] == "eval"]
    assert len(evals) == 4 and all(0.0 <= float(r["eval/phi"]) <= 1.0 for r in evals)
    assert all(r["kind"] != "eval" for r in rows[0])


def test_champion_eval_is_due_at_each_multiple_once_and_a_resumed_run_starts_after_its_frames():
    algo = types.SimpleNamespace(frames=0)
    evaluator = ChampionEval(100, start=0)
    due = []
    for frames in (40, 99, 100, 150, 230, 240, 300):
        algo.frames = frames
        if evaluator.due(algo):
            due.append(frames)
            evaluator.last_frames = frames
    assert due == [100, 230, 300]
    resumed = ChampionEval(100, start=250)
    algo.frames = 260
    assert not resumed.due(algo)
    algo.frames = 300
    assert resumed.due(algo)
    assert not ChampionEval(0).due(algo)
    with pytest.raises(ValueError, match="every must be an integer >= 0"):
        ChampionEval(-1)


def test_an_algorithm_before_its_first_generation_has_nothing_to_evaluate():
    algo_cls, config_cls = ALGORITHMS["ccea"]
    algo = algo_cls(apply_overrides(config_cls(), {"mainland": {"population_size": 6, "num_elites": 2}}))
    assert evaluate_elites(algo).numel() == 0 and ChampionEval(1)(algo) == {}
    algo.step()
    phi = evaluate_elites(algo, episodes=4)
    assert phi.shape == (2,) and bool(((phi >= 0) & (phi <= 1)).all())


def test_rliable_statistics_on_a_hand_made_summary():
    """Five runs 0, 0.25, 0.5, 0.75, 1: the IQM is the mean of the middle half, (0.25 * 0.75 + 0.5 + 0.75 * 0.25)
    / 1.5 = 0.5 (rliable trims 25% at each end, weighting the partial runs); the intervals stay in [0, 1], and a
    method never improves on itself (probability 0.5)."""
    scores = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    est = iqm_and_mean({"a": scores, "b": np.array([1.0, 1.0, 1.0, 0.9, 1.0])})
    assert est["a"]["iqm"].value == pytest.approx(0.5) and est["a"]["mean"].value == pytest.approx(0.5)
    for name in ("a", "b"):
        for stat in ("iqm", "mean"):
            e = est[name][stat]
            assert 0.0 <= e.low <= e.value <= e.high <= 1.0
    assert est["b"]["iqm"].value == pytest.approx(1.0)
    assert probability_of_improvement(scores, scores).value == pytest.approx(0.5)
    better = probability_of_improvement(scores + 2.0, scores)
    assert better.value == 1.0 and better.low == 1.0
