"""The mining env in a plain TorchRL PPO pipeline: ``Collector``, ``ClipPPOLoss``, ``GAE``, a replay buffer.

    python examples/mining_ppo.py      # 20 iterations of 3,000 frames of cooperative mining, 30-50 s

Nothing here is daim-torchrl but ``make_env``: the rest is TorchRL's multi-agent PPO as for a VMAS task. A
team's agents sit under the ``"agents"`` group: ``("agents", "observation")`` ``(num_envs, 12, 16)``,
``("agents", "action")`` ``(num_envs, 12, 3)`` in [-1, 1], ``("agents", "reward")`` ``(num_envs, 12, 1)``
(the dense reward of the paper's islands). Done flags are per team, at the root, and the team fitness phi in
[0, 1] is ``("team", "fitness")``. One MLP shared by every agent (IPPO) acts, which ignores that the classes
are asymmetric.
"""

from __future__ import annotations

import logging

import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from daim_torchrl.envs import make_env


def main(iterations: int = 20, *, num_envs: int = 60, epochs: int = 4, minibatch_size: int = 500,
         lr: float = 3e-4, seed: int = 0) -> dict:
    """Train IPPO on cooperative mining (coupling 3, 12 agents a team) for ``iterations`` collector batches.

    Args:
        iterations: collector batches; each is ``num_envs`` teams x 50 steps (one episode per team).
        num_envs: teams stepped at once (the env's batch size).
        epochs: passes over each batch.
        minibatch_size: team-steps per PPO minibatch.
        lr: Adam learning rate.
        seed: torch and env seed.

    Returns:
        ``{"reward", "return", "phi", "loss", "weight_change"}``: per iteration, the mean agent reward per
        step and per episode, the mean team fitness at the episodes' ends and the mean PPO loss; and how far
        the policy's weights moved (L2 norm of the change).
    """
    torch.manual_seed(seed)
    torch.set_num_threads(1)  # one thread is the fastest setting on a busy CPU (docs/performance.md)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # TorchRL logs every buffer it allocates
    steps = 50  # the paper's episode length, MiningConfig.max_steps
    frames_per_batch = num_envs * steps

    # The env: one row per team; RewardSum adds ("agents", "episode_reward"), each agent's return so far.
    base = make_env("cooperative_mining", num_envs=num_envs, seed=seed)
    env = TransformedEnv(base, RewardSum(in_keys=base.reward_keys, out_keys=[("agents", "episode_reward")]))
    obs_dim = env.observation_spec["agents", "observation"].shape[-1]
    action_spec = env.full_action_spec_unbatched["agents", "action"]

    # Policy: a tanh-squashed Gaussian whose mean and scale come from one MLP shared by the agents.
    mlp = {"n_agents": env.n_agents, "centralised": False, "share_params": True, "depth": 2, "num_cells": 64,
           "activation_class": nn.Tanh}
    policy_net = nn.Sequential(
        MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=2 * action_spec.shape[-1], **mlp),
        NormalParamExtractor(),
    )
    policy = ProbabilisticActor(
        TensorDictModule(policy_net, in_keys=[("agents", "observation")],
                         out_keys=[("agents", "loc"), ("agents", "scale")]),
        spec=env.full_action_spec_unbatched, in_keys=[("agents", "loc"), ("agents", "scale")],
        out_keys=[("agents", "action")], distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
    )
    # Critic: each agent's value from its own observation (centralised=True: from the whole team's).
    critic = ValueOperator(MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=1, **mlp),
                           in_keys=[("agents", "observation")])

    collector = Collector(env, policy, frames_per_batch=frames_per_batch,
                          total_frames=frames_per_batch * iterations, auto_register_policy_transforms=False)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(frames_per_batch),
                                    sampler=SamplerWithoutReplacement(), batch_size=minibatch_size)
    loss_module = ClipPPOLoss(policy, critic, clip_epsilon=0.2, entropy_coeff=1e-3, normalize_advantage=False)
    # The reward is per agent, so GAE needs done flags per agent too: the keys `per_agent_done` fills in.
    loss_module.set_keys(reward=("agents", "reward"), action=("agents", "action"), done=("agents", "done"),
                         terminated=("agents", "terminated"))
    loss_module.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optim = torch.optim.Adam(loss_module.parameters(), lr)
    start = weights(policy)

    history: dict[str, list[float]] = {"reward": [], "return": [], "phi": [], "loss": []}
    try:
        for i, batch in enumerate(collector):  # batch: (num_envs, steps)
            per_agent_done(batch, env.n_agents)
            with torch.no_grad():
                loss_module.value_estimator(batch, params=loss_module.critic_network_params,
                                            target_params=loss_module.target_critic_network_params)
            buffer.extend(batch.reshape(-1))
            losses = []
            for _ in range(epochs):
                for _ in range(frames_per_batch // minibatch_size):
                    loss_vals = loss_module(buffer.sample())
                    loss = loss_vals["loss_objective"] + loss_vals["loss_critic"] + loss_vals["loss_entropy"]
                    loss.backward()
                    nn.utils.clip_grad_norm_(loss_module.parameters(), 1.0)
                    optim.step()
                    optim.zero_grad()
                    losses.append(loss.item())
            collector.update_policy_weights_()

            episode_end = batch["next", "done"].squeeze(-1)
            history["reward"].append(batch["next", "agents", "reward"].mean().item())
            history["return"].append(batch["next", "agents", "episode_reward"][episode_end].mean().item())
            history["phi"].append(batch["next", "team", "fitness"].squeeze(-1)[episode_end].mean().item())
            history["loss"].append(sum(losses) / len(losses))
            print(f"iteration {i}: mean reward {history['reward'][-1]:.4f} per step, "
                  f"{history['return'][-1]:.3f} per episode; team phi at episode end "
                  f"{history['phi'][-1]:.3f}; loss {history['loss'][-1]:.4f}")
    finally:
        collector.shutdown()
    history["weight_change"] = float((weights(policy) - start).norm())
    return history


def weights(module: nn.Module) -> torch.Tensor:
    """A copy of every parameter of ``module`` as one flat vector."""
    return nn.utils.parameters_to_vector(module.parameters()).detach().clone()


def per_agent_done(batch: TensorDict, n_agents: int) -> None:
    """Copy the team's ``("next", "done")`` and ``("next", "terminated")`` (``(..., 1)``) to every agent as
    ``("next", "agents", "done")`` (``(..., n_agents, 1)``), the reward's shape, as TorchRL's VMAS scripts
    do."""
    for key in ("done", "terminated"):
        flag = batch["next", key]
        batch["next", "agents", key] = flag.unsqueeze(-2).expand(*flag.shape[:-1], n_agents, 1)


if __name__ == "__main__":
    main()
