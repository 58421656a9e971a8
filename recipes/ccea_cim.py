"""CCEA (the mainland alone, Algorithm 3) on common interest mining, logging best and mean phi against frames.

    python recipes/ccea_cim.py                                   # defaults: c=3, 1M frames, CSV logger
    python recipes/ccea_cim.py env.coupling=6 seed=3 max_frames=200000
    python recipes/ccea_cim.py resume=runs/ccea_cim          # continue a stopped run

Every field of ``CCEAConfig`` (``daim_torchrl/algorithms/ccea.py``) and ``RunConfig``
(``daim_torchrl/recipe.py``) can be overridden as ``<field>=...`` (nested: ``env.coupling=6``); an
unknown key stops the run before any work.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from daim_torchrl.recipe import register_hydra_configs, run_recipe

register_hydra_configs()


@hydra.main(version_base="1.3", config_path=str(Path(__file__).parent / "configs"), config_name="ccea_cim")
def main(cfg: DictConfig) -> None:
    run_dir = run_recipe("ccea", OmegaConf.to_container(cfg, resolve=True))
    print(f"run written to {run_dir}/")


if __name__ == "__main__":
    main()
