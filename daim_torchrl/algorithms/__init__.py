"""Algorithms as compositions of the shared parts: CCEA (mainland only); DA-IM and the baselines follow."""

from daim_torchrl.algorithms.base import Algorithm, load_checkpoint, run, save_checkpoint, split_seeds
from daim_torchrl.algorithms.ccea import CCEA, CCEAConfig, EnvConfig

#: Algorithm registry: name -> (class, config class).
ALGORITHMS = {"ccea": (CCEA, CCEAConfig)}

__all__ = ["ALGORITHMS", "CCEA", "Algorithm", "CCEAConfig", "EnvConfig", "load_checkpoint", "run", "save_checkpoint", "split_seeds"]
