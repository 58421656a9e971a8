"""One part on its own: the mainland (a CCEA with ask/tell) evolving teams of your own ``nn.Module``.

    python examples/mainland_custom_module.py    # 150 generations of 64 teams, common interest mining, 25-50 s

The mainland never touches an env: ``ask()`` gives the teams to play (a class and a policy id per slot), you
score them however you like, ``tell(fitness)`` makes the next generation (Algorithm 3 of the paper). Here the
scoring is ``evaluate_teams`` on the mining env, and the policies are a network of our own (LayerNorm, SiLU),
which the mainland keeps in one ``ModulePool`` per class and runs for every slot at once with ``torch.vmap``.

The mainland alone is the weakest method on this problem (docs/results.md; DA-IM adds islands that learn each
class's skill). Random teams almost never refine an ore, so teams of equal phi are ranked by their ore
transitions (the recipes' ``tie_break="transitions"``), which gives selection something to climb before phi
moves.
"""

from __future__ import annotations

import torch
from torch import nn

from daim_torchrl.envs import make_env
from daim_torchrl.mainland import Mainland, MainlandConfig
from daim_torchrl.operators import tie_break_keys
from daim_torchrl.rollout import evaluate_teams


class MyPolicy(nn.Module):
    """Any network mapping ``(..., obs_dim)`` to ``(..., 3)`` actions in [-1, 1] will do, as long as it runs
    under ``torch.vmap`` (no in-place ops on its input, no data-dependent control flow)."""

    def __init__(self, obs_dim: int, hidden: int = 32) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Linear(obs_dim, hidden), nn.LayerNorm(hidden), nn.SiLU())
        self.move = nn.Linear(hidden, 2)  # velocity
        self.fire = nn.Linear(hidden, 1)  # the action's third entry: > 0 fires

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.body(obs)
        return torch.cat([self.move(h), self.fire(h)], dim=-1).tanh()


def main(generations: int = 150, *, population_size: int = 64, eval_episodes: int = 64,
         seed: int = 0) -> dict:
    """Evolve ``population_size`` teams of ``MyPolicy`` agents on common interest mining.

    Args:
        generations: mainland generations (ask, evaluate, tell), one episode per team each.
        population_size: teams per generation (one env row each).
        eval_episodes: fresh episodes on which the final best team is scored.
        seed: seed of the env and of the mainland's randomness.

    Returns:
        ``{"best_phi", "mean_phi", "champion_phi", "champion"}``: per generation, the best and the mean team
        fitness phi; the final best team's mean phi on fresh episodes; and that team as
        ``(classes, modules)``, one class id and one ``MyPolicy`` per slot.
    """
    torch.set_num_threads(1)  # one thread is the fastest setting on a busy CPU (docs/performance.md)
    env = make_env("common_interest_mining", num_envs=population_size, seed=seed)  # 12 agents, 3 classes
    obs_dim = env.observation_spec["agents", "observation"].shape[-1]  # 24 in common interest mining
    mainland = Mainland.random(
        # class_blocks and team_policy keep a class's agents in a team on one shared policy through
        # crossover and mutation (docs/mainland.md); mutation_std 0.1, not the default 0.02, moves faster
        # at this budget.
        MainlandConfig(population_size=population_size, num_elites=4, crossover="class_blocks",
                       mutation_unit="team_policy", mutation_std=0.1),
        MyPolicy(obs_dim),                       # the architecture: copied, re-initialised for every policy
        composition=env.config.default_classes,  # the class of each of the 12 slots, in every team
        num_classes=env.config.num_classes,
        shared_init=True,  # a class's agents in a team start on one policy, so they move together
        generator=torch.Generator().manual_seed(seed),
    )

    best, mean = [], []
    for generation in range(generations):
        teams = mainland.ask()                                                     # (population_size, 12)
        result = evaluate_teams(env, mainland.pools, teams, record_trajectories=False)
        # Rank by phi, then by ore transitions; keep the elites, breed and mutate the rest.
        told = mainland.tell(result["phi"], tie_break=tie_break_keys(result, "transitions"))
        best.append(told.best_phi)
        mean.append(told.mean_phi)
        if generation % 10 == 0 or generation == generations - 1:
            print(f"generation {generation}: best phi {told.best_phi:.3f}, mean {told.mean_phi:.3f}")

    # The best team of the last generation on fresh episodes: its phi above is one episode, a lucky draw.
    champion = mainland.elites[:1]                                                 # a one-team TeamBatch
    fresh = make_env("common_interest_mining", num_envs=eval_episodes, seed=seed + 1)
    fresh.set_layout(env.layout)  # the ore map it evolved on; new spawns and observation radii
    scored = evaluate_teams(fresh, mainland.pools, champion, episodes_per_team=eval_episodes)
    champion_phi = float(scored["phi"][0])
    # Its policies, back as MyPolicy modules: save them, fine-tune them, run them anywhere.
    classes, ids = champion.classes[0].tolist(), champion.policy_ids[0].tolist()
    modules = [mainland.pools[c].as_module(i) for c, i in zip(classes, ids, strict=True)]
    print(f"best team: phi {champion_phi:.3f} on {eval_episodes} fresh episodes; its policies are "
          f"{type(modules[0]).__name__} modules")
    return {"best_phi": best, "mean_phi": mean, "champion_phi": champion_phi, "champion": (classes, modules)}


if __name__ == "__main__":
    main()
