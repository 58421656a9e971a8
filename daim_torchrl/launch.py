"""The body of every recipe script: hydra reads the overrides, :func:`~daim_torchrl.recipe.run_recipe` runs.

A bad config or an unusable run directory prints one line and exits 2 (no traceback: the line names the
field); a run stopped by SIGINT / SIGTERM prints where its checkpoint is and exits 128 + the signal number.
Real crashes keep their traceback.
"""

from __future__ import annotations

import sys
from pathlib import Path

#: The recipes' hydra YAML, shipped with the package (``daim <recipe>`` runs from any install).
CONFIGS_DIR = Path(__file__).resolve().parent / "configs"


def launch(recipe: str, argv: list[str] | None = None) -> None:
    """Run recipe ``recipe`` (``daim_torchrl/configs/<recipe>.yaml``) with hydra overrides ``argv`` (default:
    ``sys.argv[1:]``); ``--multirun seed=0,1`` runs each seed in its own run directory. ``--help`` (or ``-h``)
    prints every field with the value this command would run (:func:`help_for`) and runs nothing."""
    import hydra
    from omegaconf import OmegaConf

    from daim_torchrl.config import ConfigError
    from daim_torchrl.recipe import RECIPES, RunInterrupted, register_hydra_configs, run_recipe
    from daim_torchrl.rundir import RunError

    if recipe not in RECIPES:
        _fail(f"unknown recipe {recipe!r}; recipes: {', '.join(RECIPES)}")
    configs = CONFIGS_DIR
    if not (configs / f"{recipe}.yaml").is_file():
        _fail(f"{configs / recipe}.yaml not found: the package's recipe configs are missing (reinstall daim-torchrl)")
    algorithm = RECIPES[recipe][0]
    overrides = sys.argv[1:] if argv is None else argv
    bad = unknown_override(algorithm, overrides)
    if bad is not None:
        _fail(bad)
    if "--help" in overrides or "-h" in overrides:  # help_for registers the configs itself
        try:
            print(help_for(recipe, [o for o in overrides if o not in ("--help", "-h")]))
        except ConfigError as err:
            _fail(str(err))
        return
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


def help_for(recipe: str, overrides: list[str]) -> str:
    """``--help`` of ``recipe`` with ``overrides``: :func:`~daim_torchrl.recipe.help_text` of the config hydra
    composes for that command (the recipe's YAML, its preset, the overrides), naming the preset that runs."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from daim_torchrl.recipe import RECIPES, help_text, register_hydra_configs

    register_hydra_configs()
    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        composed = OmegaConf.to_container(compose(config_name=recipe, overrides=overrides), resolve=True)
    preset = next((o.split("=", 1)[1] for o in reversed(overrides) if o.startswith("preset=")), None)
    if preset is None:
        defaults = OmegaConf.to_container(OmegaConf.load(CONFIGS_DIR / f"{recipe}.yaml")).get("defaults", [])
        preset = next((d["preset"] for d in defaults if isinstance(d, dict) and "preset" in d), None)
    source = ", ".join(filter(None, [f"preset={preset}" if preset else "", f"{recipe}.yaml",
                                     "these overrides" if any("=" in o for o in overrides) else ""]))
    return f"{recipe}: the {RECIPES[recipe][0]} recipe (daim-torchrl)\n\n" + help_text(RECIPES[recipe][0], composed, source)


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


__all__ = ["CONFIGS_DIR", "help_for", "launch", "unknown_override"]
