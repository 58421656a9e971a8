"""MRL, Malthusian RL (Leibo et al. 2019; species with adaptive shares on 5 islands, docs/baselines.md) on cooperative mining.

    python recipes/mrl_cm.py                                  # writes runs/mrl_cm/seed0/
    python recipes/mrl_cm.py env.coupling=6 seed=3 logger=wandb
    python recipes/mrl_cm.py --multirun seed=0,1,2            # runs/mrl_cm/seed0/, seed1/, seed2/
    python recipes/mrl_cm.py resume=runs/mrl_cm/seed0         # continue a stopped run (or resume=auto)
    python recipes/mrl_cm.py --help                           # every field with its default and docstring

Writes ``runs/<name>/seed<seed>/``: ``config.json``, ``metrics.csv``, ``log.txt``, ``checkpoint.pt``, the
logger's files and the plots. Every field of ``MRLConfig`` (``daim_torchrl/algorithms/mrl.py``) and ``RunConfig``
(``daim_torchrl/recipe.py``) can be overridden as ``<field>=...`` (nested: ``env.coupling=6``); a bad field
stops the run before any work with one line naming it. Also runnable as ``daim mrl_cm [overrides]``.
"""

from daim_torchrl.launch import launch

if __name__ == "__main__":
    launch("mrl_cm")
