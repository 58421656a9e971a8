"""CCEA (the mainland alone, Algorithm 3) on common interest mining.

    python recipes/ccea_cim.py                                  # writes runs/ccea_cim/seed0/
    python recipes/ccea_cim.py env.coupling=6 seed=3 logger=wandb
    python recipes/ccea_cim.py --multirun seed=0,1,2            # runs/ccea_cim/seed0/, seed1/, seed2/
    python recipes/ccea_cim.py resume=runs/ccea_cim/seed0         # continue a stopped run (or resume=auto)
    python recipes/ccea_cim.py --help                           # every field with its default and docstring

Writes ``runs/<name>/seed<seed>/``: ``config.json``, ``metrics.csv``, ``log.txt``, ``checkpoint.pt``, the
logger's files and the plots. Every field of ``CCEAConfig`` (``daim_torchrl/algorithms/ccea.py``) and ``RunConfig``
(``daim_torchrl/recipe.py``) can be overridden as ``<field>=...`` (nested: ``env.coupling=6``); a bad field
stops the run before any work with one line naming it. Also runnable as ``daim ccea_cim [overrides]``.
"""

from daim_torchrl.launch import launch

if __name__ == "__main__":
    launch("ccea_cim")
