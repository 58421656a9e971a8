"""MERL (Majumdar et al. 2020, its public code's values; docs/baselines.md) on common interest mining.

    python recipes/merl_cim.py                                  # writes runs/merl_cim/seed0/
    python recipes/merl_cim.py env.coupling=6 seed=3 logger=wandb
    python recipes/merl_cim.py --multirun seed=0,1,2            # runs/merl_cim/seed0/, seed1/, seed2/
    python recipes/merl_cim.py resume=runs/merl_cim/seed0         # continue a stopped run (or resume=auto)
    python recipes/merl_cim.py --help                           # every field with its default and docstring

Writes ``runs/<name>/seed<seed>/``: ``config.json``, ``metrics.csv``, ``log.txt``, ``checkpoint.pt``, the
logger's files and the plots. Every field of ``MERLConfig`` (``daim_torchrl/algorithms/merl.py``) and ``RunConfig``
(``daim_torchrl/recipe.py``) can be overridden as ``<field>=...`` (nested: ``env.coupling=6``); a bad field
stops the run before any work with one line naming it. Also runnable as ``daim merl_cim [overrides]``.
"""

from daim_torchrl.launch import launch

if __name__ == "__main__":
    launch("merl_cim")
