"""``python -m daim_torchrl`` (or ``daim``): list the recipes, presets, environments and algorithms."""

from __future__ import annotations

import argparse
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    from daim_torchrl import __version__
    from daim_torchrl.algorithms import ALGORITHMS, PRESETS
    from daim_torchrl.envs import ENVS
    from daim_torchrl.recipe import RECIPES

    parser = argparse.ArgumentParser(prog="daim", description="daim-torchrl: recipes, presets and registries")
    parser.parse_args(argv)
    print(f"daim-torchrl {__version__}\n")
    print("recipes (python recipes/<name>.py [overrides]):")
    for name, (algorithm, problem) in RECIPES.items():
        print(f"  {name:<10} {algorithm:<5} on {problem}")
    print("\npresets of the daim recipes (preset=<name>):")
    for name, make in PRESETS.items():
        cfg = make()
        print(
            f"  {name:<7} population {cfg.mainland.population_size}, N = {cfg.generations} generations and "
            f"{cfg.island.num_updates} island updates per iteration"
        )
    print(f"\nenvironments (make_env): {', '.join(ENVS)}")
    print(f"algorithms: {', '.join(ALGORITHMS)}")
    recipes_dir = Path(__file__).resolve().parents[1] / "recipes"
    if recipes_dir.is_dir():
        print(f"recipes directory: {recipes_dir}")


if __name__ == "__main__":
    main()
