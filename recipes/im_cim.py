"""IM, the Island Model (Dixit and Tumer; PPO islands, docs/baselines.md) on common interest mining.

    python recipes/im_cim.py                                  # writes runs/im_cim/seed0/
    python recipes/im_cim.py env.coupling=6 seed=3 logger=wandb
    python recipes/im_cim.py --multirun seed=0,1,2            # runs/im_cim/seed0/, seed1/, seed2/
    python recipes/im_cim.py resume=runs/im_cim/seed0         # continue a stopped run (or resume=auto)
    python recipes/im_cim.py --help                           # every field with its default and docstring

Writes ``runs/<name>/seed<seed>/``: ``config.json``, ``metrics.csv``, ``log.txt``, ``checkpoint.pt``, the
logger's files and the plots. Every field of ``IMConfig`` (``daim_torchrl/algorithms/im.py``) and ``RunConfig``
(``daim_torchrl/recipe.py``) can be overridden as ``<field>=...`` (nested: ``env.coupling=6``); a bad field
stops the run before any work with one line naming it. Also runnable as ``daim im_cim [overrides]``.
"""

from daim_torchrl.launch import launch

if __name__ == "__main__":
    launch("im_cim")
