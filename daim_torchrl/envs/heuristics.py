"""Scripted teams for the mining problems: a coordinated heuristic and a uniform random team.

The heuristic reads the full state from the TensorDict (it is a scripted oracle, not a learned policy): every
agent of a class heads for the same target ore and always fires. Targets, per class ``c`` of each team:

* an ore ``c`` can act on now (it is at a stage where ``c`` is required) scores ``distance / value``, where the
  distance is measured from the centroid of all the classes that ore needs (so excavators and drillers pick
  the *same* gold ore);
* otherwise the class waits at the ore closest to becoming actionable for it (fewest stages to go), so that
  excavators trail rovers and refiners trail both;
* the class moves its agents straight at the target, at most ``max_speed`` per step, landing exactly on it.

Used by tests (the default maps must let it refine >= 90% of the value in 50 steps) and by the DDPG test
of the islands issue, where it scripts the classes that are not being trained.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from daim_torchrl import keys
from daim_torchrl.envs.config import NUM_CLASSES, MiningConfig, mining_rules


class HeuristicTeam:
    """Coordinated scripted team, usable as a TorchRL policy: ``td -> td`` writing ``("agents", "action")``.

    Args:
        config: the env's :class:`MiningConfig`.
        classes: if given, only slots of these classes are written; the other slots keep the action already in
            the TensorDict (lets a learner control one class while the heuristic scripts the others).

    Examples:
        >>> from daim_torchrl.envs import make_env
        >>> env = make_env("cooperative_mining", num_envs=4, seed=0)
        >>> td = env.rollout(50, HeuristicTeam(env.config), break_when_any_done=False)
        >>> phi = td["next", "team", "fitness"].amax(1)  # a row that terminates early is then reset
        >>> bool((phi >= 0.9).all())
        True
    """

    def __init__(self, config: MiningConfig, classes: tuple[int, ...] | None = None) -> None:
        self.config = config
        self.classes = classes
        self._rules = {}

    def _tables(self, device: torch.device):
        if device not in self._rules:
            self._rules[device] = mining_rules(self.config.problem, device)
        return self._rules[device]

    def actions(self, td: TensorDictBase) -> torch.Tensor:
        """Heuristic actions (B, S, 3) for the state in ``td``."""
        cfg = self.config
        rules = self._tables(td.device if td.device is not None else torch.device("cpu"))
        pos = td.get(keys.AGENT_POSITION)  # (B, S, 2)
        class_index = td.get(keys.AGENT_CLASS)  # (B, S)
        ore_pos = td.get(keys.ORE_POSITION)  # (B, K, 2)
        kind = td.get(keys.ORE_KIND)  # (B, K)
        stage = td.get(keys.ORE_STAGE)
        value = td.get(keys.ORE_VALUE)
        ns = cfg.num_stages

        onehot = torch.nn.functional.one_hot(class_index, NUM_CLASSES).to(pos.dtype)  # (B, S, 3)
        count = onehot.sum(1)  # (B, 3)
        centroid = torch.einsum("bsc,bsd->bcd", onehot, pos) / count.clamp(min=1).unsqueeze(-1)  # (B, 3, 2)

        active = stage < ns
        required = rules.required[kind, stage.clamp(max=ns - 1)] & active.unsqueeze(-1)  # (B, K, 3)
        present = (count > 0).unsqueeze(1)  # (B, 1, 3)
        req_f = (required & present).to(pos.dtype)
        # Reference point per ore: centroid of the classes it needs (B, K, 2).
        joint = torch.einsum("bkc,bcd->bkd", req_f, centroid) / req_f.sum(-1, keepdim=True).clamp(min=1)
        d_joint = torch.linalg.vector_norm(ore_pos - joint, dim=-1).unsqueeze(-1)  # (B, K, 1)
        d_own = torch.linalg.vector_norm(ore_pos.unsqueeze(2) - centroid.unsqueeze(1), dim=-1)  # (B, K, 3)

        act_score = torch.where(required, d_joint / value.unsqueeze(-1), torch.inf)
        # Waiting: stages still to go before the class's act stage, then distance.
        to_go = rules.act_stage.view(1, 1, NUM_CLASSES) - stage.unsqueeze(-1)  # (B, K, 3)
        wait_score = torch.where((to_go > 0) & active.unsqueeze(-1), 1e4 * to_go + d_own, torch.inf)
        score = torch.minimum(act_score, 1e8 + wait_score)  # actionable always wins
        target = score.argmin(1)  # (B, 3)
        has_target = torch.isfinite(score.amin(1))  # (B, 3)

        slot_target = target.gather(1, class_index)  # (B, S)
        goal = ore_pos.gather(1, slot_target.unsqueeze(-1).expand(-1, -1, 2))  # (B, S, 2)
        delta = goal - pos
        norm = torch.linalg.vector_norm(delta, dim=-1, keepdim=True)
        move = delta / norm.clamp(min=cfg.max_speed)
        move = torch.where(has_target.gather(1, class_index).unsqueeze(-1), move, torch.zeros_like(move))
        fire = torch.ones_like(move[..., :1])
        return torch.cat([move, fire], -1)

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        action = self.actions(td)
        if self.classes is not None and keys.ACTION in td.keys(True):
            keep = torch.isin(td.get(keys.AGENT_CLASS), torch.tensor(self.classes, device=action.device))
            action = torch.where(keep.unsqueeze(-1), action, td.get(keys.ACTION))
        td.set(keys.ACTION, action)
        return td


class RandomTeam:
    """Uniform random actions in [-1, 1]^3 for every slot (the 'random team' baseline), as a TorchRL policy.

    Args:
        generator: torch generator for reproducible actions (on the env's device).
    """

    def __init__(self, generator: torch.Generator | None = None) -> None:
        self.generator = generator

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        B, S = td.get(keys.AGENT_CLASS).shape
        pos = td.get(keys.AGENT_POSITION)
        a = torch.rand(B, S, 3, generator=self.generator, device=pos.device, dtype=pos.dtype) * 2 - 1
        td.set(keys.ACTION, a)
        return td
