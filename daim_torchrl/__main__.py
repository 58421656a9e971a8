"""``daim`` (or ``python -m daim_torchrl``): list the recipes, presets, environments and algorithms;
``daim <recipe> [overrides]`` runs a recipe, as ``python recipes/<recipe>.py [overrides]`` does."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    from daim_torchrl import __version__
    from daim_torchrl.algorithms import ALGORITHMS, PRESETS, DAIMConfig
    from daim_torchrl.algorithms.daim import PRESET_DOCS
    from daim_torchrl.envs import ENVS
    from daim_torchrl.recipe import RECIPES

    args = sys.argv[1:] if argv is None else list(argv)
    if args and args[0] in RECIPES:
        from daim_torchrl.launch import launch

        launch(args[0], args[1:])
        return
    parser = argparse.ArgumentParser(
        prog="daim",
        description="daim-torchrl: list recipes, presets and registries; `daim <recipe> [overrides]` runs a recipe",
    )
    parser.add_argument("recipe", nargs="?", choices=list(RECIPES), help="a recipe to run, followed by its overrides")
    parser.parse_args(args)
    print(f"daim-torchrl {__version__}\n")
    print("recipes (daim <name> [overrides], or python recipes/<name>.py [overrides]; --help lists the fields):")
    for name, (algorithm, problem) in RECIPES.items():
        print(f"  {name:<10} {algorithm:<5} on {problem}")
    print("\npresets of the daim recipes (preset=<name>):")
    width = max(map(len, PRESETS))
    for name in PRESETS:
        cfg = DAIMConfig.preset(name)
        print(f"  {name:<{width}}  {PRESET_DOCS[name]}; population {cfg.mainland.population_size}, "
              f"N = {cfg.generations}")
    print(f"\nenvironments (make_env): {', '.join(ENVS)}")
    print(f"algorithms: {', '.join(ALGORITHMS)}")
    recipes_dir = Path(__file__).resolve().parents[1] / "recipes"
    if recipes_dir.is_dir():
        print(f"recipes directory: {recipes_dir}")


if __name__ == "__main__":
    main()
