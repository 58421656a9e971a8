"""DA-IM (Algorithm 2) on common interest mining.

    python recipes/daim_cim.py                                  # laptop preset: about 10 minutes on 2 cores
    python recipes/daim_cim.py preset=paper                     # the paper's N = 1000 (hours on a laptop)
    python recipes/daim_cim.py env.coupling=6 seed=3 logger=wandb
    python recipes/daim_cim.py resume=runs/daim_cim         # continue a stopped run

Writes ``runs/<name>/``: ``config.json``, ``checkpoint.pt``, the logger's files, ``fitness.png``, ``mu.png``,
``eav.png``, ``behavior_space.png`` and ``best_team.gif``. Every field of ``DAIMConfig``
(``daim_torchrl/algorithms/daim.py``) and ``RunConfig`` (``daim_torchrl/recipe.py``) can be overridden as
``<field>=...`` (nested: ``env.coupling=6``, ``mainland.num_elites=20``); an unknown key stops the run before any work.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from daim_torchrl.recipe import register_hydra_configs, run_recipe

register_hydra_configs()


@hydra.main(version_base="1.3", config_path=str(Path(__file__).parent / "configs"), config_name="daim_cim")
def main(cfg: DictConfig) -> None:
    run_dir = run_recipe("daim", OmegaConf.to_container(cfg, resolve=True))
    print(f"run written to {run_dir}/")


if __name__ == "__main__":
    main()
