"""The learners of a run, updated together: one batched stack when they can be, else one after another.

:class:`LearnerGroup` is what DA-IM (the islands' theta^pg trained every generation), MERL and the other
algorithms with a learner per class or species call: its :meth:`LearnerGroup.update` updates the named learners
with :class:`~daim_torchrl.learners.DDPGStack`, :class:`~daim_torchrl.learners.TD3Stack` or
:class:`~daim_torchrl.learners.PPOStack` when all are local learners of one type, architecture and config, and otherwise calls each learner's own ``update`` in turn (learners in Ray
actors, which update at once on their own cores, or learners of different sizes), saying why once.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase

from daim_torchrl.learners.ddpg import DDPGLearner
from daim_torchrl.learners.ddpg_stack import DDPGStack
from daim_torchrl.learners.ppo import PPOLearner
from daim_torchrl.learners.ppo_stack import PPOStack
from daim_torchrl.learners.stack import LearnerStack
from daim_torchrl.learners.td3 import TD3Learner
from daim_torchrl.learners.td3_stack import TD3Stack

#: Learner type -> the stack that batches it.
STACKS: dict[type, type[LearnerStack]] = {DDPGLearner: DDPGStack, TD3Learner: TD3Stack, PPOLearner: PPOStack}


def _warn(message: str) -> None:
    warnings.warn(message, stacklevel=3)


class LearnerGroup:
    """Learners updated together (one ``update`` call for all of them).

    Args:
        notify: ``notify(message)`` for the one line said when learners cannot batch (the run's log); default a
            ``UserWarning``.
        batched: False updates one learner after another always (the reference the stacks are tested against).

    Examples:
        >>> from daim_torchrl.policies import ActorConfig
        >>> group = LearnerGroup()
        >>> print(group.why_not([DDPGLearner(ActorConfig(obs_dim=16), seed=0), TD3Learner(ActorConfig(obs_dim=16), seed=0)]))
        learners of types ['DDPGLearner', 'TD3Learner'] (a stack batches learners of one type: DDPGLearner, TD3Learner, PPOLearner)
    """

    def __init__(self, *, notify: Callable[[str], None] | None = None, batched: bool = True) -> None:
        self.notify = notify or _warn
        self.batched = batched
        self._said = False

    @staticmethod
    def stack_of(learners: Sequence) -> tuple[LearnerStack | None, str | None]:
        """``(stack, None)`` when ``learners`` can update as one stack, else ``(None, why not)``."""
        types = {type(learner) for learner in learners}
        if len(types) != 1 or next(iter(types)) not in STACKS:
            return None, (f"learners of types {sorted(t.__name__ for t in types)} (a stack batches learners of one "
                          f"type: {', '.join(t.__name__ for t in STACKS)})")
        try:
            return STACKS[next(iter(types))](learners), None
        except (TypeError, ValueError) as err:
            return None, str(err)

    @classmethod
    def why_not(cls, learners: Sequence) -> str | None:
        """Why ``learners`` cannot update as one stack, or None when they can."""
        return cls.stack_of(learners)[1]

    def update(
        self,
        learners: Sequence,
        data: Sequence,
        *args,
        reward_fns: Sequence[Callable[[TensorDictBase], torch.Tensor] | None] | None = None,
    ) -> list:
        """Update every learner, ``learners[k]`` on ``data[k]`` with ``reward_fns[k]``: ``data`` are replay buffers
        and ``args`` the number of minibatch steps (DDPG, TD3), or episode batches and no ``args`` (PPO).

        Returns:
            Per learner its update statistics, as its own ``update`` returns them (for learners in Ray actors, the
            stand-ins' pending results).
        """
        learners = list(learners)
        if not learners:
            return []
        reward_fns = [None] * len(learners) if reward_fns is None else list(reward_fns)
        stack, reason = self.stack_of(learners) if self.batched else (None, "batched=False")
        if stack is not None:
            return stack.update(data, *args, reward_fns=reward_fns)
        if self.batched and not self._said:
            self.notify(f"learners update one after another, not in one batched stack: {reason}")
            self._said = True
        # Every update is sent before any result is read: learners in Ray actors update at once.
        return [learner.update(item, *args, reward_fn=fn)
                for learner, item, fn in zip(learners, data, reward_fns, strict=True)]


__all__ = ["STACKS", "LearnerGroup"]
