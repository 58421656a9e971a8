"""Learning curve of per-class DDPG on one class's dense reward, the other classes scripted.

The "DDPG learns" experiment of ``tests/learners/test_ddpg.py`` at a larger scale. Class 0 (rovers in cooperative
mining) is trained by :class:`~daim_torchrl.learners.DDPGLearner` with its default :class:`DDPGConfig` (or the
learning rates given); classes 1 and 2 are scripted by ``HeuristicTeam(cfg, classes=(1, 2))``. Every round collects one episode of ``--num-envs``
teams into the class's replay buffer (``ClassReplayBuffers``, default ``ReplayConfig``: 200k rows, batch 256):
half the teams' rovers run the learner's actor plus N(0, ``--noise``) noise, the other half uniform random
actions. Then ``--updates-per-round`` DDPG minibatches, then the noiseless actor is evaluated on a fixed set of
spawns (a fresh env of the training seed, so the same ore map and the same spawns at every evaluation).

Reports the rovers' mean dense reward r_d per evaluation (mean over class-0 slots and valid steps), per seed,
with two references on the same spawns: uniform random rovers and the heuristic rovers. Writes a PNG (matplotlib)
and prints a markdown table. Asserts nothing.

Run: ``python experiments/ddpg_learning_curve.py [--seeds 0 1 2 --rounds 20 --updates-per-round 250]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.buffers import ClassReplayBuffers, ReplayConfig
from daim_torchrl.envs import make_env
from daim_torchrl.envs.heuristics import HeuristicTeam
from daim_torchrl.learners import DDPGConfig, DDPGLearner
from daim_torchrl.policies import ActorConfig

TRAINED_CLASS = 0


@torch.no_grad()
def run_episode(env, others: HeuristicTeam, rover_action, *, record: bool):
    """One episode of every env row; ``rover_action(td) -> (B, S, 3)`` acts for the trained class.

    Returns the mean dense reward of the trained class's slots over the valid steps and, if ``record``, their
    transitions as replay rows (batch ``(N,)``, the keys of ``daim_torchrl.buffers.TRANSITION_KEYS``).
    """
    td = env.reset()
    B, S = env.num_envs, env.team_size
    mine = td.get(keys.AGENT_CLASS) == TRAINED_CLASS
    alive = torch.ones(B, dtype=torch.bool, device=env.device)
    reward_sum, count, rows = 0.0, 0, []
    for _ in range(env.config.max_steps):
        obs = td.get(keys.OBSERVATION)
        td.set(keys.ACTION, rover_action(td))
        td = others(td)
        nxt = env.step(td).get(keys.NEXT)
        mask = mine & alive.unsqueeze(-1)
        reward = nxt.get(keys.AGENT_REWARD)
        reward_sum += float(reward.squeeze(-1)[mask].sum())
        count += int(mask.sum())
        if record:
            step = {
                keys.OBSERVATION: obs,
                keys.ACTION: td.get(keys.ACTION),
                keys.NEXT_OBSERVATION: nxt.get(keys.OBSERVATION),
                keys.NEXT_AGENT_REWARD: reward,
                keys.NEXT_DONE: nxt.get(keys.DONE).unsqueeze(1).expand(B, S, 1),
                keys.NEXT_TERMINATED: nxt.get(keys.TERMINATED).unsqueeze(1).expand(B, S, 1),
            }
            rows.append(TensorDict({k: v[mask] for k, v in step.items()}, batch_size=[int(mask.sum())]))
        alive = alive & ~nxt.get(keys.DONE).squeeze(-1)
        td = nxt
        if not bool(alive.any()):
            break
    return reward_sum / count, (torch.cat(rows) if record else None)


def actor_policy(learner: DDPGLearner):
    def act(td):
        obs = td.get(keys.OBSERVATION)
        return learner.actor(TensorDict({keys.OBSERVATION: obs}, batch_size=obs.shape[:1])).get(keys.ACTION)

    return act


def behaviour_policy(learner: DDPGLearner, noise: float, gen: torch.Generator):
    greedy_policy = actor_policy(learner)

    def act(td):
        greedy = greedy_policy(td)
        noisy = (greedy + noise * torch.randn(greedy.shape, generator=gen)).clamp(-1, 1)
        uniform = torch.rand(greedy.shape, generator=gen) * 2 - 1
        first_half = (torch.arange(greedy.shape[0]) < greedy.shape[0] // 2).view(-1, 1, 1)
        return torch.where(first_half, noisy, uniform)

    return act


def run_seed(args, seed: int) -> dict:
    make = dict(num_envs=args.num_envs, seed=seed, coupling=args.coupling)
    env = make_env(args.env, **make)
    others = HeuristicTeam(env.config, classes=(1, 2))

    def evaluate(policy) -> float:
        eval_env = make_env(args.env, **make)  # same map and spawns at every evaluation
        return run_episode(eval_env, others, policy, record=False)[0]

    gen = torch.Generator().manual_seed(seed + 1)
    random_ref = evaluate(lambda td: torch.rand(*td.get(keys.AGENT_CLASS).shape, 3, generator=gen) * 2 - 1)
    heuristic_ref = evaluate(HeuristicTeam(env.config).actions)
    learner = DDPGLearner(ActorConfig(obs_dim=env.config.obs_dim), ddpg_config(args), seed=seed)
    buffer = ClassReplayBuffers(3, ReplayConfig(), seed=seed)[TRAINED_CLASS]
    updates, rewards, losses = [0], [evaluate(actor_policy(learner))], []
    start = time.perf_counter()
    for _ in range(args.rounds):
        _, rows = run_episode(env, others, behaviour_policy(learner, args.noise, gen), record=True)
        buffer.extend(rows)
        losses.append(learner.update(buffer, args.updates_per_round))
        updates.append(learner.num_updates)
        rewards.append(evaluate(actor_policy(learner)))
        print(
            f"seed {seed} updates {updates[-1]:5d} rows {len(buffer):6d} r_d {rewards[-1]:.3f} "
            f"loss_value {losses[-1]['loss_value']:.4f} ({time.perf_counter() - start:.0f} s)",
            flush=True,
        )
    return {
        "seed": seed,
        "updates": updates,
        "reward": rewards,
        "random": random_ref,
        "heuristic": heuristic_ref,
        "seconds": time.perf_counter() - start,
    }


def ddpg_config(args) -> DDPGConfig:
    overrides = {"actor_lr": args.actor_lr, "critic_lr": args.critic_lr}
    return DDPGConfig(**{k: v for k, v in overrides.items() if v is not None})


def plot(results: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for res in results:
        ax.plot(res["updates"], res["reward"], marker="o", markersize=3, label=f"DDPG, seed {res['seed']}")
    mean_random = sum(r["random"] for r in results) / len(results)
    mean_heuristic = sum(r["heuristic"] for r in results) / len(results)
    ax.axhline(mean_heuristic, color="grey", linestyle="--", label="heuristic rovers")
    ax.axhline(mean_random, color="grey", linestyle=":", label="uniform random rovers")
    ax.set_xlabel("DDPG minibatch updates")
    ax.set_ylabel("rovers' mean dense reward r_d")
    ax.set_ylim(0, 1)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="cooperative_mining")
    parser.add_argument("--coupling", type=int, default=3)
    parser.add_argument("--num-envs", type=int, default=64, help="teams per collection round")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--updates-per-round", type=int, default=250)
    parser.add_argument(
        "--noise", type=float, default=0.3, help="std of the behaviour noise on the actor half"
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--actor-lr", type=float, default=None, help="default: DDPGConfig's")
    parser.add_argument("--critic-lr", type=float, default=None, help="default: DDPGConfig's")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("docs/img/ddpg_curve.png"))
    parser.add_argument("--json", type=Path, default=None, help="also write the curves as JSON here")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    cfg = ddpg_config(args)
    results = [run_seed(args, seed) for seed in args.seeds]
    title = (
        f"DDPG on class 0 of {args.env} (coupling {args.coupling}), classes 1-2 heuristic\n"
        f"{args.num_envs} teams/round, {args.updates_per_round} updates/round, "
        f"actor lr {cfg.actor_lr:g}, critic lr {cfg.critic_lr:g}"
    )
    plot(results, args.out, title)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))

    print(f"\nwrote {args.out}\n")
    print("| updates | " + " | ".join(f"seed {r['seed']}" for r in results) + " | mean |")
    print("|---|" + "---|" * (len(results) + 1))
    for i, n in enumerate(results[0]["updates"]):
        values = [r["reward"][i] for r in results]
        print(f"| {n} | " + " | ".join(f"{v:.3f}" for v in values) + f" | {sum(values) / len(values):.3f} |")
    for name in ("random", "heuristic"):
        values = [r[name] for r in results]
        print(
            f"| {name} rovers | "
            + " | ".join(f"{v:.3f}" for v in values)
            + f" | {sum(values) / len(values):.3f} |"
        )
    print("\nseconds per seed: " + ", ".join(f"{r['seconds']:.0f}" for r in results))


if __name__ == "__main__":
    main()
