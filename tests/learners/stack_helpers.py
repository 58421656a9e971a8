"""Shared by the learner-stack tests: fixed replay and episode data, and learners built in a chosen dtype."""

from __future__ import annotations

import contextlib

import torch
from tensordict import TensorDict

from daim_torchrl import keys


class FixedReplay:
    """A replay buffer that hands out its rows in order: ``sample()`` the next ``batch_size``, ``sample(n)`` the next
    n. Two copies over the same rows give a stack (one ``sample(S * B)``) and a learner's own loop (S
    ``sample()`` calls) the same minibatches."""

    def __init__(self, rows: TensorDict, batch_size: int) -> None:
        self.rows, self.batch_size, self.cursor = rows, batch_size, 0

    def __len__(self) -> int:
        return self.rows.shape[0]

    def sample(self, n: int | None = None) -> TensorDict:
        n = self.batch_size if n is None else n
        out = self.rows[self.cursor : self.cursor + n].clone()
        self.cursor += n
        return out


def replay_rows(n: int, obs_dim: int, generator: torch.Generator, dtype=torch.float32) -> TensorDict:
    """``n`` random replay rows (:data:`~daim_torchrl.buffers.LEARNER_KEYS`), a tenth of them terminal."""
    def rand(*shape):
        return torch.rand(*shape, generator=generator, dtype=dtype)
    return TensorDict({
        keys.OBSERVATION: rand(n, obs_dim) * 2 - 1, keys.ACTION: rand(n, 3) * 2 - 1,
        keys.NEXT_OBSERVATION: rand(n, obs_dim) * 2 - 1, keys.NEXT_AGENT_REWARD: rand(n, 1),
        keys.NEXT_DONE: torch.zeros(n, 1, dtype=torch.bool),
        keys.NEXT_TERMINATED: torch.rand(n, 1, generator=generator) < 0.1}, batch_size=[n])


def episodes(B: int, T: int, obs_dim: int, generator: torch.Generator, dtype=torch.float32) -> TensorDict:
    """``B`` random episodes of up to ``T`` steps, each ending (done and terminated) at a random step >= 3."""
    ends = torch.randint(3, T, (B,), generator=generator)
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    done[torch.arange(B), ends] = True
    def rand(*shape):
        return torch.rand(*shape, generator=generator, dtype=dtype)
    return TensorDict({
        keys.OBSERVATION: rand(B, T, obs_dim) * 2 - 1, keys.ACTION: rand(B, T, 3) * 2 - 1,
        keys.NEXT_OBSERVATION: rand(B, T, obs_dim) * 2 - 1, keys.NEXT_AGENT_REWARD: rand(B, T, 1),
        keys.NEXT_DONE: done, keys.NEXT_TERMINATED: done.clone(),
        keys.VALID: torch.arange(T).unsqueeze(0) <= ends.unsqueeze(1)}, batch_size=[B, T])


@contextlib.contextmanager
def default_dtype(dtype: torch.dtype):
    """Build learners in ``dtype`` (their nets, targets and buffers follow torch's default dtype)."""
    before = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        yield
    finally:
        torch.set_default_dtype(before)


def max_difference(a, b) -> float:
    """Largest absolute difference between two learners' loss parameters and buffers (targets included)."""
    pairs = zip(list(a.loss.parameters()) + list(a.loss.buffers()), list(b.loss.parameters()) + list(b.loss.buffers()),
                strict=True)
    return max(float((x.detach().double() - y.detach().double()).abs().max()) if x.numel() else 0.0 for x, y in pairs)


def optimizer_difference(a, b) -> float:
    """Largest difference between two learners' Adam moments, relative to each moment tensor's largest magnitude
    (the second moments scale with the squared gradients); inf when their step counts differ."""
    worst = 0.0
    for name in ("actor_optimizer", "critic_optimizer"):
        sa, sb = getattr(a, name).state_dict()["state"], getattr(b, name).state_dict()["state"]
        if sa.keys() != sb.keys():
            return float("inf")
        for k in sa:
            if float(sa[k]["step"]) != float(sb[k]["step"]):
                return float("inf")
            for moment in ("exp_avg", "exp_avg_sq"):
                x, y = sa[k][moment].double(), sb[k][moment].double()
                worst = max(worst, float((x - y).abs().max() / y.abs().max().clamp(min=1e-30)))
    return worst
