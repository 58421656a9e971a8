"""The asymmetric mining environments (paper sections 4.1, 4.2): batched TorchRL ``EnvBase`` subclasses."""

from daim_torchrl.envs.config import MiningConfig, MiningRules, mining_rules
from daim_torchrl.envs.mining import MiningEnv, StepTensors, quadrant
from daim_torchrl.envs.registry import ENVS, EnvConfig, make_env

__all__ = ["ENVS", "EnvConfig", "MiningConfig", "MiningEnv", "MiningRules", "StepTensors", "make_env", "mining_rules", "quadrant"]
