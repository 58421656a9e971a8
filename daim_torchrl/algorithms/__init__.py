"""Algorithms as compositions of the shared parts: CCEA (mainland only), DA-IM, the baselines MERL, IM and MRL, and
the learners' team alone (the control)."""

from daim_torchrl.algorithms.base import Algorithm, load_checkpoint, run, save_checkpoint
from daim_torchrl.algorithms.ccea import CCEA, CCEAConfig
from daim_torchrl.algorithms.daim import DAIM, PRESET_ALIASES, PRESETS, DAIMConfig
from daim_torchrl.algorithms.im import IM, IMConfig
from daim_torchrl.algorithms.learners_team import LearnersTeam, LearnersTeamConfig
from daim_torchrl.algorithms.merl import MERL, MERLConfig
from daim_torchrl.algorithms.mrl import MRL, MRLConfig
from daim_torchrl.envs import EnvConfig
from daim_torchrl.seeding import split_seeds

#: Algorithm registry: name -> (class, config class).
ALGORITHMS = {"ccea": (CCEA, CCEAConfig), "daim": (DAIM, DAIMConfig), "merl": (MERL, MERLConfig), "im": (IM, IMConfig),
              "mrl": (MRL, MRLConfig), "learners_team": (LearnersTeam, LearnersTeamConfig)}



def load_run(run_dir):
    """The algorithm of a run directory (``config.json`` from ``run_recipe``), restored from its ``checkpoint.pt``."""
    import json
    from pathlib import Path

    from daim_torchrl.config import from_dict
    from daim_torchrl.rundir import CONFIG_NAME

    saved = json.loads((Path(run_dir) / CONFIG_NAME).read_text())
    algo_cls, config_cls = ALGORITHMS[saved["algorithm"]]
    algo = algo_cls(from_dict(config_cls, saved["config"]))
    load_checkpoint(run_dir, algo)
    return algo


__all__ = ["ALGORITHMS", "CCEA", "DAIM", "IM", "MERL", "MRL", "PRESETS", "PRESET_ALIASES", "Algorithm", "CCEAConfig", "DAIMConfig", "EnvConfig", "IMConfig",
           "LearnersTeam", "LearnersTeamConfig", "MERLConfig", "MRLConfig", "load_checkpoint", "load_run", "run",
           "save_checkpoint", "split_seeds"]
