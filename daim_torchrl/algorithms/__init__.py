"""Algorithms as compositions of the shared parts: CCEA (mainland only), DA-IM, and the baseline MERL."""

from daim_torchrl.algorithms.base import Algorithm, load_checkpoint, run, save_checkpoint
from daim_torchrl.algorithms.ccea import CCEA, CCEAConfig
from daim_torchrl.algorithms.daim import DAIM, PRESETS, DAIMConfig
from daim_torchrl.algorithms.merl import MERL, MERLConfig
from daim_torchrl.envs import EnvConfig
from daim_torchrl.seeding import split_seeds

#: Algorithm registry: name -> (class, config class).
ALGORITHMS = {"ccea": (CCEA, CCEAConfig), "daim": (DAIM, DAIMConfig), "merl": (MERL, MERLConfig)}

__all__ = ["ALGORITHMS", "CCEA", "DAIM", "MERL", "PRESETS", "Algorithm", "CCEAConfig", "DAIMConfig", "EnvConfig", "MERLConfig", "load_checkpoint", "run", "save_checkpoint", "split_seeds"]
