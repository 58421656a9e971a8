"""Per-class off-policy learners on replay rows: DDPG (DA-IM's islands, Algorithm 4) and TD3 (MERL's learners)."""

from daim_torchrl.learners.ddpg import STATE_ACTION_VALUE, DDPGConfig, DDPGLearner, StateActionCritic
from daim_torchrl.learners.td3 import TD3Config, TD3Learner

__all__ = ["STATE_ACTION_VALUE", "DDPGConfig", "DDPGLearner", "StateActionCritic", "TD3Config", "TD3Learner"]
