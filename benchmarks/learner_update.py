"""Seconds per update of a run's learners: one after another (each learner's own TorchRL ``update()``) against one
batched stack (``daim_torchrl.learners.LearnerGroup``), in this process, on the same data.

    python benchmarks/learner_update.py                  # the three cases below, threads=1
    python benchmarks/learner_update.py --repeats 5 --compile --vmap

Cases, at the sizes the runs use (common interest mining, observation size 24):
* ``ddpg x3``: DA-IM's islands' learners under the recipes' default: actor and critic 3 x 64, batch 256,
  100 minibatch steps each (``learners_team.updates``);
* ``td3 x3``: MERL's learners: critics 2 x 100 (twin), batch 512, 100 critic steps each;
* ``ppo x12``: MRL's 12 species (4 per class): 4 epochs of minibatches of 512 over 30-50 episodes of 50 steps
  each (one iteration's share).

Replay rows sit in TorchRL replay buffers (``TensorDictReplayBuffer``), so the loop pays TorchRL's sampling per
minibatch and the stack one draw per learner. Prints a markdown table of the median over ``--repeats`` and the
ratio. ``--compile`` adds ``torch.compile`` of the stacked DDPG losses' forward and backward (the batched step's
compute) against the same computation in eager mode; ``--vmap`` one step of TorchRL's ``DDPGLoss`` under
``torch.vmap`` over the learners' stacked parameters against the learners' own steps. ``--floor`` adds, per case,
the seconds the stacked update spends inside its matrix products (``baddbmm``/``bmm``/``mm``/``addmm``, self time
under ``torch.profiler``) and the ratio a stack whose only cost were those products would reach against the loop
(``loop / products``): the bound on what batching alone can give. The machine's speed swings: compare the ratios
of one run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from daim_torchrl import keys
from daim_torchrl.learners import (
    DDPGLearner,
    LearnerGroup,
    PPOConfig,
    PPOLearner,
    TD3Config,
    TD3Learner,
)
from daim_torchrl.learners.stack import stacked_mlp
from daim_torchrl.policies import ActorConfig

OBS = 24


def replay(n: int, batch_size: int, generator: torch.Generator) -> TensorDictReplayBuffer:
    rows = TensorDict({
        keys.OBSERVATION: torch.rand(n, OBS, generator=generator) * 2 - 1,
        keys.ACTION: torch.rand(n, 3, generator=generator) * 2 - 1,
        keys.NEXT_OBSERVATION: torch.rand(n, OBS, generator=generator) * 2 - 1,
        keys.NEXT_AGENT_REWARD: torch.rand(n, 1, generator=generator),
        keys.NEXT_DONE: torch.zeros(n, 1, dtype=torch.bool),
        keys.NEXT_TERMINATED: torch.zeros(n, 1, dtype=torch.bool)}, batch_size=[n])
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(n), batch_size=batch_size)
    buffer.extend(rows)
    return buffer


def episodes(B: int, T: int, generator: torch.Generator) -> TensorDict:
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    done[:, -1] = True
    return TensorDict({
        keys.OBSERVATION: torch.rand(B, T, OBS, generator=generator) * 2 - 1,
        keys.ACTION: torch.randn(B, T, 3, generator=generator),
        keys.NEXT_OBSERVATION: torch.rand(B, T, OBS, generator=generator) * 2 - 1,
        keys.NEXT_AGENT_REWARD: torch.rand(B, T, 1, generator=generator), keys.NEXT_DONE: done,
        keys.NEXT_TERMINATED: torch.zeros(B, T, 1, dtype=torch.bool),
        keys.VALID: torch.ones(B, T, dtype=torch.bool)}, batch_size=[B, T])


def cases(generator: torch.Generator) -> dict:
    actor = ActorConfig(obs_dim=OBS)
    ddpg = [DDPGLearner(actor, seed=c) for c in range(3)]
    td3 = [TD3Learner(actor, TD3Config(), seed=c) for c in range(3)]
    ppo = [PPOLearner(actor, PPOConfig(), seed=s) for s in range(12)]
    sizes = torch.randint(30, 51, (12,), generator=generator).tolist()
    return {
        "ddpg x3 (DA-IM's islands, batch 256, 100 steps)": (ddpg, [replay(50_000, 256, generator) for _ in ddpg], (100,)),
        "td3 x3 (MERL, batch 512, 100 steps)": (td3, [replay(100_000, 512, generator) for _ in td3], (100,)),
        "ppo x12 (MRL's species, 4 epochs, minibatch 512)": (ppo, [episodes(B, 50, generator) for B in sizes], ()),
    }


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


PRODUCTS = ("aten::baddbmm", "aten::bmm", "aten::mm", "aten::addmm")


def product_seconds(fn) -> float:
    """Seconds of one call of ``fn`` spent inside matrix products (self CPU time, ``torch.profiler``)."""
    from torch.profiler import ProfilerActivity, profile

    fn()  # warm-up
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    return sum(e.self_cpu_time_total for e in prof.key_averages() if e.key in PRODUCTS) / 1e6


def compile_probe(repeats: int) -> tuple[float, float, float]:
    """(eager ms, compiled ms, compile s) of the stacked DDPG losses' forward and backward for 3 learners."""
    L, B = 3, 256
    learner = DDPGLearner(ActorConfig(obs_dim=OBS), seed=0)
    actor_layers, critic_layers = list(learner.actor.module), list(learner.critic.module.net)

    def params(layers, requires_grad):
        out = []
        for layer in layers:
            if isinstance(layer, torch.nn.Linear):
                out += [layer.weight.detach().expand(L, -1, -1).clone().requires_grad_(requires_grad),
                        layer.bias.detach().expand(L, -1).clone().requires_grad_(requires_grad)]
        return out

    actor, critic = params(actor_layers, True), params(critic_layers, True)
    target_actor, target_critic = params(actor_layers, False), params(critic_layers, False)
    obs, next_obs = torch.rand(L, B, OBS), torch.rand(L, B, OBS)
    action, reward = torch.rand(L, B, 3), torch.rand(L, B, 1)

    def losses():
        with torch.no_grad():
            next_action = stacked_mlp(actor_layers, target_actor, next_obs)
            y = reward + 0.99 * stacked_mlp(critic_layers, target_critic, torch.cat([next_obs, next_action], -1))
        value = stacked_mlp(critic_layers, critic, torch.cat([obs, action], -1))
        q = stacked_mlp(critic_layers, [p.detach() for p in critic],
                        torch.cat([obs, stacked_mlp(actor_layers, actor, obs)], -1))
        return ((value - y) ** 2).mean() - q.mean()

    def step(fn):
        return lambda: torch.autograd.grad(fn(), actor + critic)

    eager = median_seconds(step(losses), repeats * 50) * 1e3
    start = time.perf_counter()
    compiled = torch.compile(losses)
    step(compiled)()
    build = time.perf_counter() - start
    return eager, median_seconds(step(compiled), repeats * 50) * 1e3, build


def vmap_probe(repeats: int) -> tuple[float, float]:
    """(loop ms, vmap ms) per step of 3 DDPG learners: each learner's own ``DDPGLearner._step`` against TorchRL's
    ``DDPGLoss`` under ``torch.vmap`` over the learners' stacked parameters (``TensorDict.from_module`` of each
    loss, stacked; ``to_module`` on one template loss), with each learner's own Adam and ``SoftUpdate``."""
    import copy

    learners = [DDPGLearner(ActorConfig(obs_dim=OBS), seed=c) for c in range(3)]
    generator = torch.Generator().manual_seed(1)
    buffers = [replay(4096, 256, generator) for _ in learners]
    batches = torch.stack([b.sample() for b in buffers]).exclude("index")
    template = copy.deepcopy(learners[0].loss)

    def losses(params, batch):
        template.__dict__.pop("_cache", None)  # TorchRL caches detached parameter views per call
        with params.to_module(template):
            value, _ = template.loss_value(batch)
            actor, _ = template.loss_actor(batch)
        template.__dict__.pop("_cache", None)
        return value, actor

    batched = torch.vmap(losses, (0, 0), randomness="error")

    def vmap_step():
        stacked = torch.stack([TensorDict.from_module(learner.loss) for learner in learners])
        value, actor = batched(stacked, batches)
        for learner in learners:
            learner.actor_optimizer.zero_grad(set_to_none=True)
            learner.critic_optimizer.zero_grad(set_to_none=True)
        (value.sum() + actor.sum()).backward()
        for learner in learners:
            learner.critic_optimizer.step()
            learner.actor_optimizer.step()
            learner.target_updater.step()

    def loop_step():
        for learner, batch in zip(learners, batches.unbind(0), strict=True):
            learner._step(batch, 0, 1)

    return (median_seconds(loop_step, repeats * 50) * 1e3, median_seconds(vmap_step, repeats * 50) * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--compile", action="store_true")
    parser.add_argument("--vmap", action="store_true", help="also time TorchRL's DDPGLoss under torch.vmap")
    parser.add_argument("--floor", action="store_true", help="also the stack's seconds inside matrix products")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    generator = torch.Generator().manual_seed(0)
    print(f"threads={args.threads}, median of {args.repeats}\n")
    floor = " products (s) | bound |" if args.floor else ""
    print("| learners | one after another (s) | one stack (s) | ratio |" + floor)
    print("|---|---|---|---|" + ("---|---|" if args.floor else ""))
    for name, (learners, data, extra) in cases(generator).items():
        states = [learner.state_dict() for learner in learners]

        def call_of(group: LearnerGroup, learners=learners, data=data, extra=extra, states=states):
            def call():
                for learner, state in zip(learners, states, strict=True):
                    learner.load_state_dict(state)
                group.update(learners, data, *extra)
            return call

        loop = median_seconds(call_of(LearnerGroup(batched=False)), args.repeats)
        stack = median_seconds(call_of(LearnerGroup()), args.repeats)
        row = f"| {name} | {loop:.3f} | {stack:.3f} | {loop / stack:.2f}x |"
        if args.floor:
            products = product_seconds(call_of(LearnerGroup()))
            row += f" {products:.3f} | {loop / products:.2f}x |"
        print(row, flush=True)
    if args.vmap:
        loop, vmapped = vmap_probe(args.repeats)
        print(f"\nTorchRL's DDPGLoss under torch.vmap over 3 learners' stacked parameters (batch 256), one step with "
              f"each learner's own Adam and SoftUpdate: {vmapped:.2f} ms, against {loop:.2f} ms for the learners' "
              f"own steps one after another ({loop / vmapped:.2f}x)")
    if args.compile:
        eager, compiled, build = compile_probe(args.repeats)
        print(f"\ntorch.compile of the stacked DDPG losses (3 learners, batch 256), forward + backward: eager "
              f"{eager:.2f} ms, compiled {compiled:.2f} ms ({eager / compiled:.2f}x), compile {build:.1f} s")


if __name__ == "__main__":
    from _report import run  # benchmarks/_report.py: --json PATH

    run(main)
