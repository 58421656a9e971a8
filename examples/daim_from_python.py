"""DA-IM from Python, without the recipe: a config from a preset, a run, its metrics, its best team.

    python examples/daim_from_python.py        # 200 k frames of common interest mining, 1-2 min

The recipes (``python recipes/daim_cim.py``) do the same with a run directory, checkpoints, plots and a
progress bar; here every step is one call you can change. Nothing is written outside ``out_dir``.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import torch

from daim_torchrl.algorithms import DAIM, DAIMConfig, run
from daim_torchrl.config import to_dict
from daim_torchrl.envs import EnvConfig
from daim_torchrl.evaluation import evaluate_elites
from daim_torchrl.logging import RunLogger, read_metrics


def main(max_frames: int = 200_000, *, seed: int = 0, eval_episodes: int = 64,
         out_dir: str | Path | None = None, **overrides) -> dict:
    """Run DA-IM on common interest mining (coupling 3) for about ``max_frames`` frames.

    Args:
        max_frames: frame budget (team-environment steps); an iteration of the ``daim`` preset is about 42 k.
        seed: the run's root seed, split into one seed per component (same seed, same run on CPU).
        eval_episodes: fresh episodes on which each elite team is scored at the end.
        out_dir: where ``metrics.csv`` goes; None: a temporary directory, removed at the end.
        **overrides: any ``DAIMConfig`` field, e.g. ``generations=5`` or ``mainland={"population_size": 20}``
            (a dict changes only the sub-fields it names).

    Returns:
        ``{"history", "rows", "champion_phi", "elite_phi", "best_team"}``: the per-iteration metric dicts, the
        rows of ``metrics.csv``, the champion's mean phi on fresh episodes, every elite team's, and the
        champion's ``(classes, policies)``: per slot, a class id and the paper's actor as a
        ``TensorDictModule`` (``policy.module`` is the plain MLP: observation ``(..., 24)`` -> action
        ``(..., 3)``).
    """
    torch.set_num_threads(1)  # one thread is the fastest setting on a busy CPU (docs/performance.md)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # TorchRL logs every replay buffer it allocates

    # 1. The config: the recipes' default preset, on the problem we want, with any changes on top.
    config = DAIMConfig.preset("daim", env=EnvConfig(name="common_interest_mining", coupling=3), seed=seed,
                               **overrides)
    algo = DAIM(config)
    print(f"one iteration needs at least {algo.iteration_frames():,} frames ({config.generations} mainland "
          f"generations of {config.mainland.population_size} teams, then the islands)")

    # 2. Log every iteration to metrics.csv ("none": no TorchRL logger on top; "csv", "wandb" and
    #    "tensorboard" add one). ``algo.step()`` adds "frames" and "iteration" to its metrics, which
    #    metrics.csv keeps as columns of their own: they are passed apart.
    with tempfile.TemporaryDirectory() as scratch:
        run_dir = Path(out_dir if out_dir is not None else scratch)
        run_dir.mkdir(parents=True, exist_ok=True)
        logger = RunLogger("none", run_dir, exp_name="daim_from_python", config=to_dict(config), seed=seed)
        with logger:

            @algo.on_iteration
            def log_iteration(a: DAIM, metrics: dict) -> None:
                values = {k: v for k, v in metrics.items() if k not in ("frames", "iteration")}
                logger.log("iteration", values, frames=a.frames, iteration=a.iteration,
                           generation=a.generation)
                print(f"iteration {a.iteration}: {a.frames:,} frames, best phi of the last generation "
                      f"{metrics['mainland/best_phi']:.3f}")

            # 3. Run. The budget is checked at every mainland generation: an iteration that passes it is
            #    cut there (``result.reason`` says why the run stopped; a later ``run`` call with a larger
            #    budget finishes the cut iteration).
            result = run(algo, max_frames=max_frames, progress=False)
            rows = read_metrics(logger.metrics_csv)
    print(f"stopped ({result.reason}) after {algo.iteration} iterations, {algo.frames:,} frames; "
          f"best single-episode phi {algo.best_phi:.3f}")

    # 4. The metrics: the same values in memory (``result.history``) and in metrics.csv (``rows``).
    for row in rows:
        print(f"  metrics.csv: frames {row['frames']:,.0f}  mainland/best_phi "
              f"{row['mainland/best_phi']:.3f}  diag/phi/elite_mean {row['diag/phi/elite_mean']:.3f}")

    # 5. The best team, scored on fresh episodes. One lucky episode says little: ``evaluate_elites`` plays
    #    each elite team (best first) for ``eval_episodes`` new episodes in an env of its own, apart from
    #    training. ``elite_teams()`` gives the same teams and the pools their policy ids index.
    elite_phi = evaluate_elites(algo, episodes=eval_episodes)
    pools, elites = algo.elite_teams()
    champion = elites[0]
    classes = champion.classes[0].tolist()
    ids = champion.policy_ids[0].tolist()
    policies = [pools[c].as_module(i) for c, i in zip(classes, ids, strict=True)]
    names = algo.env_config.class_names
    print(f"champion: {[names[c] for c in classes]}")
    print(f"champion phi on {eval_episodes} fresh episodes: {float(elite_phi[0]):.3f} "
          f"(elite teams: {[round(float(p), 3) for p in elite_phi]})")
    return {"history": result.history, "rows": rows, "champion_phi": float(elite_phi[0]),
            "elite_phi": elite_phi, "best_team": (classes, policies)}


if __name__ == "__main__":
    main()
