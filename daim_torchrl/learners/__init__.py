"""Per-class learners: DDPG (DA-IM's islands, Algorithm 4) and TD3 (MERL's learners), off-policy on replay rows,
and PPO, on-policy on its own episodes (IM's islands)."""

from daim_torchrl.learners.ddpg import STATE_ACTION_VALUE, DDPGConfig, DDPGLearner, StateActionCritic
from daim_torchrl.learners.ppo import PPOConfig, PPOLearner
from daim_torchrl.learners.td3 import TD3Config, TD3Learner

__all__ = ["STATE_ACTION_VALUE", "DDPGConfig", "DDPGLearner", "PPOConfig", "PPOLearner", "StateActionCritic", "TD3Config", "TD3Learner"]
