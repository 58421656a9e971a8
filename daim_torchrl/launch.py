"""The body of every recipe script: hydra reads the overrides, :func:`~daim_torchrl.recipe.run_recipe` runs.

A bad config or an unusable run directory prints one line and exits 2 (no traceback: the line names the
field); a run stopped by SIGINT / SIGTERM prints where its checkpoint is and exits 128 + the signal number.
Real crashes keep their traceback.
"""

from __future__ import annotations

import sys
from pathlib import Path

#: The repository's ``recipes/`` directory (scripts and their hydra YAML), next to the package in a checkout.
RECIPES_DIR = Path(__file__).resolve().parents[1] / "recipes"


def launch(recipe: str, argv: list[str] | None = None) -> None:
    """Run recipe ``recipe`` (``recipes/configs/<recipe>.yaml``) with hydra overrides ``argv`` (default:
    ``sys.argv[1:]``); ``--multirun seed=0,1`` runs each seed in its own run directory."""
    import hydra
    from omegaconf import OmegaConf

    from daim_torchrl.config import ConfigError
    from daim_torchrl.recipe import RECIPES, RunInterrupted, register_hydra_configs, run_recipe
    from daim_torchrl.rundir import RunError

    if recipe not in RECIPES:
        _fail(f"unknown recipe {recipe!r}; recipes: {', '.join(RECIPES)}")
    configs = RECIPES_DIR / "configs"
    if not (configs / f"{recipe}.yaml").is_file():
        _fail(f"{configs / recipe}.yaml not found: recipes run from a source checkout (pip install -e .)")
    algorithm = RECIPES[recipe][0]
    overrides = sys.argv[1:] if argv is None else argv
    bad = unknown_override(algorithm, overrides)
    if bad is not None:
        _fail(bad)
    register_hydra_configs()

    def task(cfg) -> None:
        try:
            run_dir = run_recipe(algorithm, OmegaConf.to_container(cfg, resolve=True))
        except (ConfigError, RunError) as err:
            _fail(str(err))
        except RunInterrupted as err:
            print(str(err), file=sys.stderr)
            sys.exit(err.exit_code)
        print(f"run written to {run_dir}/")

    main = hydra.main(version_base="1.3", config_path=str(configs), config_name=recipe)(task)
    saved_argv = sys.argv
    sys.argv = [recipe, *overrides]
    try:
        main()
    finally:
        sys.argv = saved_argv


def _fail(message: str) -> None:
    """The one line of a bad config or run directory, and exit code 2 (as argparse uses for bad usage)."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def unknown_override(algorithm: str, overrides: list[str]) -> str | None:
    """One line naming the first ``key=value`` override whose key is no field of the recipe (hydra's own
    message spans six lines), or None. Hydra's flags, ``hydra.*``, ``preset=`` and ``+``/``~`` keys pass."""
    from daim_torchrl.recipe import recipe_schema

    schema = recipe_schema(algorithm)
    for item in overrides:
        if item.startswith(("-", "+", "~", "hydra.", "hydra/")) or "=" not in item:
            continue
        key = item.split("=", 1)[0]
        if key == "preset":
            continue
        node, path = schema, []
        for part in key.split("."):
            path.append(part)
            if not isinstance(node, dict) or part not in node:
                where = ".".join(path[:-1])
                allowed = ", ".join(sorted(node)) if isinstance(node, dict) else "(none: not a group)"
                return f"{'.'.join(path)}: unknown key; allowed {'under ' + where if where else 'at the top level'}: {allowed}"
            node = node[part]
    return None


__all__ = ["RECIPES_DIR", "launch", "unknown_override"]
