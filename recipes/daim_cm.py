"""DA-IM (Algorithm 2) on cooperative mining.

    python recipes/daim_cm.py                                  # writes runs/daim_cm/seed0/
    python recipes/daim_cm.py preset=paper                     # the paper's N = 1000 (hours on a laptop)
    python recipes/daim_cm.py env.coupling=6 seed=3 logger=wandb
    python recipes/daim_cm.py --multirun seed=0,1,2            # runs/daim_cm/seed0/, seed1/, seed2/
    python recipes/daim_cm.py resume=runs/daim_cm/seed0         # continue a stopped run (or resume=auto)
    python recipes/daim_cm.py --help                           # every field with its default and docstring

Writes ``runs/<name>/seed<seed>/``: ``config.json``, ``metrics.csv``, ``log.txt``, ``checkpoint.pt``, the
logger's files and the plots. Every field of ``DAIMConfig`` (``daim_torchrl/algorithms/daim.py``) and ``RunConfig``
(``daim_torchrl/recipe.py``) can be overridden as ``<field>=...`` (nested: ``env.coupling=6``); a bad field
stops the run before any work with one line naming it. Also runnable as ``daim daim_cm [overrides]``.
"""

from daim_torchrl.launch import launch

if __name__ == "__main__":
    launch("daim_cm")
