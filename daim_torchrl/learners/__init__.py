"""Per-class learners: DDPG (DA-IM's islands, Algorithm 4) and TD3 (MERL's learners), off-policy on replay rows,
and PPO, on-policy on its own episodes (IM's islands); the stacks that update many learners of one architecture
at once, and :class:`LearnerGroup`, which picks a stack or the loop."""

from daim_torchrl.learners.ddpg import STATE_ACTION_VALUE, DDPGConfig, DDPGLearner, StateActionCritic
from daim_torchrl.learners.ddpg_stack import DDPGStack
from daim_torchrl.learners.group import LearnerGroup
from daim_torchrl.learners.ppo import PPOConfig, PPOLearner
from daim_torchrl.learners.ppo_stack import PPOStack
from daim_torchrl.learners.td3 import TD3Config, TD3Learner
from daim_torchrl.learners.td3_stack import TD3Stack

__all__ = ["STATE_ACTION_VALUE", "DDPGConfig", "DDPGLearner", "DDPGStack", "LearnerGroup", "PPOConfig", "PPOLearner", "PPOStack",
           "StateActionCritic", "TD3Config", "TD3Learner", "TD3Stack"]
