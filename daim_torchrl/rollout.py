"""``evaluate_teams``: the one place that runs teams in the environment during training.

Every optimizer (mainland, ES) hands teams to this function and reads back fitness; none of them touches the
env (paper: Algorithm 3 line 3 ``evaluate(t)``; Algorithm 1 line 3 ``F(theta + sigma eps)``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.envs.mining import MiningEnv
from daim_torchrl.policies import PolicyPool, gather_slots
from daim_torchrl.teams import TeamBatch


@torch.no_grad()
def evaluate_teams(
    env: MiningEnv,
    pools: Sequence[PolicyPool],
    teams: TeamBatch,
    *,
    episodes_per_team: int = 1,
    record_trajectories: bool = True,
    workspace: dict | None = None,
    compile_policies: bool = False,
    action_noise: float = 0.0,
    noise_slots: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    random_actions: bool = False,
    clip_noise: bool = True,
) -> TensorDict:
    """Run every team of ``teams`` for one episode (or ``episodes_per_team``) in the batched ``env``.

    Each team occupies one env row; the class of every slot is set at reset from ``teams.classes``, its
    policy's weights are gathered once per episode and all slots act in one batched call per step. A team's
    episode ends at its first ``done``; later steps of that row are not counted and are marked invalid. Teams
    beyond ``env.num_envs`` run in successive chunks; a last partial chunk is padded and the padding ignored.

    Args:
        env: a :class:`MiningEnv` whose ``team_size`` matches ``teams``.
        pools: one :class:`PolicyPool` per class, indexed by class id.
        teams: (num_teams, team_size) compositions.
        episodes_per_team: E episodes per team, each with fresh spawns and observation radii; phi is averaged.
        record_trajectories: include per-agent trajectories (set False for cheaper fitness-only evaluation).
        workspace: a dict owned by the caller, reused across calls to keep the gathered-weight buffers (saves
            allocating ``num_envs * team_size`` policies' weights every episode).
        compile_policies: run the policies through ``torch.compile`` (:class:`GatheredPolicies` ``compile``):
            equal to float tolerance, faster for many distinct policies, compiled on the first call per shape.
            With an env built with ``compile_rules=True`` the policy forward is traced into the env's compiled
            step (:meth:`MiningEnv.act_and_step` with :meth:`GatheredPolicies.functional`): one fused graph per
            step.
        action_noise: std of Gaussian noise added to the actions of the ``noise_slots`` (N, S) bool slots (all
            when None), drawn from ``generator``; ``random_actions``: uniform actions there instead.
        clip_noise: clip the noisy actions to [-1, 1] before they are recorded (False: the env clips them and
            the trajectories hold the unclipped Gaussian draws, whose density PPO needs).

    Returns:
        TensorDict with batch size ``[num_teams]``:

        * ``"phi"`` (num_teams,): team fitness phi, mean over the E episodes (equation 4, normalized);
        * ``"phi_episodes"`` (num_teams, E);
        * ``("team", "class_fitness")`` (num_teams, 3): f_i, mean over episodes (Algorithm 2 line 13);
        * ``"frames"`` (num_teams,) int64: team-environment steps used (one frame = one team step);
        * ``"dense_return"`` (num_teams,): the episode's sum of the dense island reward r_d, averaged over the
          team's agents (and episodes);
        * ``("agents", "class")``, ``("agents", "policy_id")`` (num_teams, team_size);
        * ``"trajectories"`` (if recorded), batch dims (num_teams, E, team_size, T) with ``T = max_steps``:
          ``("agents", "observation")``, ``("agents", "action")``, ``("next", "agents", "observation")``,
          ``("next", "agents", "reward")`` (dense r_d), ``("next", "agents", "transitions")`` (the ore transitions
          of the slot's class at that step), ``("next", "agents", "in_range")`` (whether the agent stood where
          its firing counts, ``MiningEnv``'s key), ``("next", "done")``, ``("next", "terminated")``,
          ``"valid"``, ``("agents", "class")``, ``("agents", "policy_id")``.

    Raises:
        ValueError: team size differs from the env's, a pool's policies take another observation size than the
            env's (:func:`check_observation_size`, before any step), ``episodes_per_team < 1``, or a slot refers
            to a missing class or policy (see :meth:`TeamBatch.validate`). An action of the wrong size is
            refused by the env's step, naming the action spec's shape.
    """
    if teams.team_size != env.team_size:
        raise ValueError(f"teams have team_size {teams.team_size} but env has team_size {env.team_size}")
    if not isinstance(episodes_per_team, int) or episodes_per_team < 1:
        raise ValueError(f"episodes_per_team must be an integer >= 1, got {episodes_per_team!r}")
    check_observation_size(env, pools)
    teams.validate([len(p) for p in pools])
    if not (action_noise >= 0.0 and math.isfinite(action_noise)):
        raise ValueError(f"action_noise must be a finite number >= 0, got {action_noise!r}")
    if (action_noise > 0 or random_actions) and compile_policies and env.compile_rules:
        raise ValueError(
            "action_noise and random_actions need the unfused step: pass compile_policies=False or an env without "
            "compile_rules"
        )
    if noise_slots is None:
        noise_slots = torch.ones(teams.num_teams, teams.team_size, dtype=torch.bool, device=env.device)
    if noise_slots.shape != (teams.num_teams, teams.team_size):
        raise ValueError(f"noise_slots must have shape {(teams.num_teams, teams.team_size)}, got {tuple(noise_slots.shape)}")
    noise_rows = noise_slots.to(env.device).repeat_interleave(episodes_per_team, 0)
    E = episodes_per_team
    rows = teams.to(env.device).repeat_interleave(E)
    B = env.num_envs
    chunks = []
    for start in range(0, rows.num_teams, B):
        part = rows[start : start + B]
        n = part.num_teams
        if n < B:
            pad = torch.full((B - n,), n - 1, dtype=torch.long, device=env.device)
            part = TeamBatch.cat([part, part[pad]])
        explore = None
        if action_noise > 0 or random_actions:
            mask = noise_rows[start : start + B]
            if n < B:
                mask = torch.cat([mask, mask[pad]])
            explore = _exploration(mask, action_noise, random_actions, generator, clip_noise)
        chunks.append(_run_episode(env, pools, part, record_trajectories, workspace, compile_policies, explore)[:n])
    out = torch.cat(chunks) if len(chunks) > 1 else chunks[0]

    num_teams = teams.num_teams
    out = out.reshape(num_teams, E)
    result = TensorDict(
        {
            keys.PHI: out.get(keys.PHI).mean(1),
            "phi_episodes": out.get(keys.PHI),
            keys.CLASS_FITNESS: out.get(keys.CLASS_FITNESS).mean(1),
            keys.FRAMES: out.get(keys.FRAMES).sum(1),
            keys.DENSE_RETURN: out.get(keys.DENSE_RETURN).mean(1),
            keys.AGENT_CLASS: teams.classes.to(env.device),
            keys.POLICY_ID: teams.policy_ids.to(env.device),
        },
        batch_size=[num_teams],
        device=env.device,
    )
    if record_trajectories:
        result.set(keys.TRAJECTORIES, out.get(keys.TRAJECTORIES))
    return result


def _policy_input_size(pool: PolicyPool) -> int | None:
    """The observation size a pool's policies take, read from shapes: ``cfg.obs_dim`` of a :class:`PolicyPool`
    of the paper's MLP; for a :class:`~daim_torchrl.policies.module_pool.ModulePool`, ``in_features`` of its
    module when the module is an ``nn.Linear`` or an ``nn.Sequential`` that begins with one. ``None`` when the
    shapes do not say (any other architecture: its first matmul then reports a mismatch)."""
    if pool.cfg is not None:
        return pool.cfg.obs_dim
    module = getattr(pool, "module", None)
    while isinstance(module, torch.nn.Sequential) and len(module) > 0:
        module = module[0]
    if isinstance(module, torch.nn.Linear) and module.in_features > 0:
        return module.in_features
    return None


def check_observation_size(env: MiningEnv, pools: Sequence[PolicyPool | None]) -> None:
    """Raise ValueError naming both sizes when a pool's policies take another observation size than ``env``
    gives (``keys.OBSERVATION`` ``(num_envs, team_size, obs_dim)``), before anything runs: the observation-side
    twin of the env's action check. Integers only, once per call of :func:`evaluate_teams` or
    :func:`render_team`, never per step.

    Args:
        env: the env the policies will act in; its size is ``env.config.obs_dim``.
        pools: one pool per class (``None`` for a class without one), as for :func:`evaluate_teams`.

    Raises:
        ValueError: ``pools[c]``'s input size differs from the env's observation size. The input size is
            ``cfg.obs_dim`` of a :class:`PolicyPool` of the paper's MLP, ``in_features`` of a ``ModulePool``'s
            module that is or begins with an ``nn.Linear``; a module whose input size its shapes do not say is
            not checked here (its first matmul reports the mismatch).
    """
    obs_dim = env.config.obs_dim
    for c, pool in enumerate(pools):
        size = None if pool is None else _policy_input_size(pool)
        if size is not None and size != obs_dim:
            fix = f"PolicyPool(ActorConfig(obs_dim={obs_dim}), ...)" if pool.cfg is not None else (
                f"a ModulePool whose module's first layer takes {obs_dim} inputs"
            )
            raise ValueError(
                f"pools[{c}] takes observations of size {size} (its policies' input size), but the env's "
                f"observation {keys.OBSERVATION} has size {obs_dim} (problem {env.config.problem!r}, shape "
                f"(num_envs, team_size, {obs_dim})): build the pools for obs_dim={obs_dim}, e.g. {fix}"
            )


def evaluate_learners(
    env: MiningEnv, pools: Sequence[PolicyPool], flats: Sequence[torch.Tensor], composition: torch.Tensor,
    num_teams: int, **kwargs,
) -> TensorDict:
    """``num_teams`` episodes of the learners' team: every class-c slot of ``composition`` (S,) plays ``flats[c]``
    (P,), written into entry 0 of the one-entry pool ``pools[c]`` (reused across calls). ``kwargs`` go to
    :func:`evaluate_teams` (``action_noise``, ``generator``)."""
    for pool, flat in zip(pools, flats, strict=True):
        pool.set_flat(0, flat.unsqueeze(0))
    classes = composition.reshape(1, -1).expand(num_teams, -1).clone()
    teams = TeamBatch(classes, torch.zeros_like(classes))
    return evaluate_teams(env, pools, teams, **kwargs)


def _class_override(env: MiningEnv, classes: torch.Tensor) -> TensorDict:
    """Reset overrides setting the class of every slot, ``classes`` (num_envs, team_size)."""
    B, S = classes.shape
    agents = TensorDict({keys.AGENT_CLASS[1]: classes}, batch_size=[B, S])
    return TensorDict({keys.AGENTS: agents}, batch_size=[B]).to(env.device)


def _exploration(
    mask: torch.Tensor, std: float, uniform: bool, generator: torch.Generator | None, clip: bool = True
) -> Callable[[torch.Tensor], torch.Tensor]:
    """The actions taken by the (num_envs, team_size) bool ``mask`` slots: uniform in [-1, 1]^3 (``uniform``),
    else the policies' plus N(0, std^2), clipped to [-1, 1] if ``clip`` (else the env clips it and the unclipped
    action is recorded); the other slots' actions unchanged."""
    slots = mask.unsqueeze(-1)

    def explore(action: torch.Tensor) -> torch.Tensor:
        if uniform:
            drawn = torch.rand(action.shape, generator=generator, device=action.device, dtype=action.dtype) * 2 - 1
            return torch.where(slots, drawn, action)
        eps = torch.randn(action.shape, generator=generator, device=action.device, dtype=action.dtype)
        noisy = action + std * eps * slots
        return noisy.clamp(-1.0, 1.0) if clip else noisy

    return explore


def _run_episode(
    env: MiningEnv,
    pools: Sequence[PolicyPool],
    teams: TeamBatch,
    record: bool,
    workspace: dict | None,
    compile_policies: bool = False,
    explore: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> TensorDict:
    """One episode of exactly ``env.num_envs`` teams. Returns a TensorDict of batch ``[num_envs]``.

    ``explore``: maps the policies' actions (num_envs, team_size, 3) to the actions taken (:func:`_exploration`)."""
    B, S, T = env.num_envs, env.team_size, env.config.max_steps
    td = env.reset(_class_override(env, teams.classes))
    out = None if workspace is None else workspace.get("gathered")
    policies = gather_slots(pools, teams.classes, teams.policy_ids, out=out)
    policies.compile = compile_policies
    if workspace is not None:
        workspace["gathered"] = policies
    alive = torch.ones(B, dtype=torch.bool, device=env.device)
    phi = torch.zeros(B, device=env.device)
    class_fitness = torch.zeros(B, env.config.num_classes, device=env.device)
    frames = torch.zeros(B, dtype=torch.long, device=env.device)
    dense_return = torch.zeros(B, device=env.device)
    obs_seq, act_seq, next_obs_seq, reward_seq, done_seq, term_seq, valid_seq, trans_seq, range_seq = ([] for _ in range(9))
    slot_class = teams.classes.to(env.device)
    obs = td.get(keys.OBSERVATION)
    # Compiled policies in a compiled env: the policy forward and the rules run as one fused graph per step.
    fused = policies.functional() if compile_policies and env.compile_rules else None
    for _ in range(T):
        if fused is not None:
            action, nxt = env.act_and_step(fused[0], *fused[1])
        else:
            action = policies(obs)
            if explore is not None:
                action = explore(action)
            nxt = env.step_tensors(action)  # the rules of env.step, without building TensorDicts
        terminated = nxt.terminated.squeeze(-1)
        done = terminated | nxt.truncated.squeeze(-1)
        frames += alive.long()
        phi = torch.where(alive, nxt.fitness, phi)
        if record:  # (B, S, 1): transitions of each slot's class at this step
            trans_seq.append((nxt.class_fitness - class_fitness).gather(1, slot_class).unsqueeze(-1))
        class_fitness = torch.where(alive.unsqueeze(-1), nxt.class_fitness, class_fitness)
        dense_return += alive * nxt.agent_reward.squeeze(-1).mean(-1)
        if record:
            obs_seq.append(obs)
            act_seq.append(action)
            next_obs_seq.append(nxt.observation)
            reward_seq.append(nxt.agent_reward)
            range_seq.append(nxt.in_range)
            done_seq.append(done)
            term_seq.append(terminated)
            valid_seq.append(alive)
        alive = alive & ~done
        obs = nxt.observation
        if not bool(alive.any()):
            break
    out = TensorDict(
        {keys.PHI: phi, keys.CLASS_FITNESS: class_fitness, keys.FRAMES: frames, keys.DENSE_RETURN: dense_return},
        batch_size=[B],
        device=env.device,
    )
    if record:
        steps = len(obs_seq)

        def seq(items, per_agent: bool) -> torch.Tensor:
            x = torch.stack(items, 1)  # (B, t, S, ...) or (B, t)
            if not per_agent:
                x = x.unsqueeze(2).expand(B, steps, S)
            x = x.transpose(1, 2)  # (B, S, t, ...)
            if steps < T:  # every team finished early: pad with invalid steps
                pad = torch.zeros(B, S, T - steps, *x.shape[3:], dtype=x.dtype, device=x.device)
                x = torch.cat([x, pad], 2)
            return x

        done_t = seq(done_seq, False).unsqueeze(-1)
        traj = TensorDict(
            {
                keys.OBSERVATION: seq(obs_seq, True),
                keys.ACTION: seq(act_seq, True),
                keys.NEXT_OBSERVATION: seq(next_obs_seq, True),
                keys.NEXT_AGENT_REWARD: seq(reward_seq, True),
                keys.NEXT_DONE: done_t,
                keys.NEXT_TERMINATED: seq(term_seq, False).unsqueeze(-1),
                keys.NEXT_TRANSITIONS: seq(trans_seq, True),
                keys.NEXT_IN_RANGE: seq(range_seq, True),
                keys.VALID: seq(valid_seq, False),
                keys.AGENT_CLASS: teams.classes.unsqueeze(-1).expand(B, S, T),
                keys.POLICY_ID: teams.policy_ids.unsqueeze(-1).expand(B, S, T),
            },
            batch_size=[B, S, T],
            device=env.device,
        )
        out.set(keys.TRAJECTORIES, traj)
    return out


@torch.no_grad()
def render_team(env: MiningEnv, pools: Sequence[PolicyPool], team: TeamBatch, *, size: int = 240):
    """Frames (T + 1, size, size, 3) uint8 of one episode of ``team`` (one team) in row 0 of ``env``.

    For videos of the best team; ``env`` must have ``num_envs == 1``.
    """
    import numpy as np

    if env.num_envs != 1 or team.num_teams != 1:
        raise ValueError("render_team needs an env with num_envs=1 and exactly one team")
    check_observation_size(env, pools)
    teams = team.to(env.device)
    td = env.reset(_class_override(env, teams.classes))
    policies = gather_slots(pools, teams.classes, teams.policy_ids)
    frames = [env.render(0, size=size)]
    for _ in range(env.config.max_steps):
        td.set(keys.ACTION, policies(td.get(keys.OBSERVATION)))
        nxt = env.step(td).get(keys.NEXT)
        frames.append(env.render(0, size=size))
        if bool(nxt.get(keys.DONE).any()):
            break
        td = nxt
    return np.stack(frames)
