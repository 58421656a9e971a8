"""Can the islands' learners, played together, solve the chain? Three DDPG learners, one team.

A probe for issue 11 (docs/notebook.md, "Third round"). One :class:`~daim_torchrl.learners.DDPGLearner` per
class, each trained on its own class's dense reward (r_d, plus the firing term of ``RewardConfig.fire_bonus``
with ``--fire-bonus``); every slot of a class is played by that class's learner, so the later stages' learners
see targets exactly when the first stage's learner acts. Each round: ``--teams`` episodes of the learner team
with N(0, ``--noise``^2) action noise (uniform random actions for the first ``--random-frames`` frames), every
transition to its class's replay buffer, then ``--updates`` minibatches per learner. Every ``--eval-every``
rounds the noiseless team plays 64 episodes of a fixed evaluation env: mean and best phi, and per class the mean
r_d and the ore transitions it took part in.

Every env step counts as a frame (training episodes only; the evaluations are probes and are not counted). The
probe is not a method (no mainland, no archives); it measures whether the islands' reward, in a team of
learners, carries a team to refined ores.

Run: ``python experiments/learner_team.py --problem cim --seed 0 --frames 500k``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from daim_torchrl import keys
from daim_torchrl.buffers import ClassReplayBuffers, ReplayConfig
from daim_torchrl.compare.plan import frame_count
from daim_torchrl.diagnostics import actable_kinds
from daim_torchrl.envs import make_env
from daim_torchrl.learner_reward import RewardConfig, learner_reward
from daim_torchrl.learners import DDPGConfig, DDPGLearner
from daim_torchrl.policies import ActorConfig, PolicyPool
from daim_torchrl.rollout import evaluate_learners
from daim_torchrl.seeding import split_seeds

PROBLEMS = {"cm": "cooperative_mining", "cim": "common_interest_mining"}


def shaped(cls: int, env, bonus: float, transition_bonus: float):
    """Class ``cls``'s learner reward with these bonuses (``learner_reward.learner_reward``)."""
    config = RewardConfig(fire_bonus=bonus, transition_bonus=transition_bonus)
    actable = actable_kinds(env.rules)
    return lambda batch: learner_reward(batch, cls, config, actable)


@torch.no_grad()
def evaluate(env, pools, flats) -> dict:
    composition = torch.as_tensor(env.config.default_classes)
    result = evaluate_learners(env, pools, flats, composition, env.num_envs)
    traj = result[keys.TRAJECTORIES][:, 0]  # (n, S, T)
    valid = traj.get(keys.VALID).float()
    rd = traj.get(keys.NEXT_AGENT_REWARD).squeeze(-1) * valid
    cls = result[keys.AGENT_CLASS]
    out = {"phi_mean": float(result[keys.PHI].mean()), "phi_best": float(result[keys.PHI].max())}
    fire = (traj.get(keys.ACTION)[..., 2] > 0).float()
    for c in range(3):
        m = (cls == c).unsqueeze(-1).float() * valid
        out[f"rd_{c}"] = float((rd * m).sum() / m.sum().clamp_min(1))
        out[f"transitions_{c}"] = float(result[keys.CLASS_FITNESS][:, c].mean())
        out[f"fire_{c}"] = float((fire * m).sum() / m.sum().clamp_min(1))
    return out


def run(args) -> list[dict]:
    seeds = split_seeds(args.seed, ("env", "eval", "buffers", "noise", "l0", "l1", "l2"))
    kw = {"coupling": args.coupling}
    env = make_env(PROBLEMS[args.problem], num_envs=args.teams, seed=seeds["env"], **kw)
    eval_env = make_env(PROBLEMS[args.problem], num_envs=64, seed=seeds["eval"], **kw)
    actor = ActorConfig(obs_dim=env.config.obs_dim)
    learners = [DDPGLearner(actor, DDPGConfig(gamma=args.gamma), seed=seeds[f"l{c}"]) for c in range(3)]
    buffers = ClassReplayBuffers(3, ReplayConfig(capacity=args.buffer), seed=seeds["buffers"])
    rewards = [shaped(c, env, args.fire_bonus, args.transition_bonus) for c in range(3)]
    pools = [PolicyPool(actor, 1) for _ in range(3)]
    for c in range(3):
        pools[c].add(learners[c].actor_flat().unsqueeze(0))
    gen = torch.Generator().manual_seed(seeds["noise"])
    frames, rounds, log = 0, 0, []
    start = time.perf_counter()
    budget = frame_count("--frames", args.frames)
    while frames < budget:
        result = evaluate_learners(
            env, pools, [learner.actor_flat() for learner in learners], torch.as_tensor(env.config.default_classes),
            args.teams, action_noise=args.noise, generator=gen, random_actions=frames < args.random_frames,
        )
        frames += int(result[keys.FRAMES].sum())
        buffers.extend(result[keys.TRAJECTORIES])
        for c in range(3):
            if len(buffers[c]) > 0:
                learners[c].update(buffers[c], args.updates, reward_fn=rewards[c])
        rounds += 1
        if rounds % args.eval_every == 0 or frames >= budget:
            flats = [learner.actor_flat() for learner in learners]
            row = {"frames": frames, "train_phi": float(result[keys.PHI].mean()), **evaluate(eval_env, pools, flats)}
            row["seconds"] = time.perf_counter() - start
            log.append(row)
            print(
                f"frames {frames:8d} train phi {row['train_phi']:.3f} | eval phi {row['phi_mean']:.3f} "
                f"best {row['phi_best']:.3f} | r_d " + " ".join(f"{row[f'rd_{c}']:.2f}" for c in range(3))
                + " | fire " + " ".join(f"{row[f'fire_{c}']:.2f}" for c in range(3))
                + " | f_i " + " ".join(f"{row[f'transitions_{c}']:.2f}" for c in range(3))
                + f" ({row['seconds']:.0f} s)", flush=True,
            )
    return log


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", choices=sorted(PROBLEMS), default="cim")
    parser.add_argument("--coupling", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", default="500k")
    parser.add_argument("--teams", type=int, default=16, help="training episodes per round")
    parser.add_argument("--updates", type=int, default=100, help="DDPG minibatches per learner per round")
    parser.add_argument("--noise", type=float, default=0.3)
    parser.add_argument("--random-frames", type=int, default=4000)
    parser.add_argument("--fire-bonus", type=float, default=2.0)
    parser.add_argument("--transition-bonus", type=float, default=0.0)
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--buffer", type=int, default=50_000)
    parser.add_argument("--eval-every", type=int, default=25)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    log = run(args)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": vars(args) | {"json": str(args.json)}, "log": log}, indent=1))


if __name__ == "__main__":
    main()
