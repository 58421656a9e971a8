"""Island learners: per-class off-policy policy-gradient training on the mainland's experience (Algorithm 4)."""

from daim_torchrl.learners.ddpg import STATE_ACTION_VALUE, DDPGConfig, DDPGLearner, StateActionCritic

__all__ = ["STATE_ACTION_VALUE", "DDPGConfig", "DDPGLearner", "StateActionCritic"]
