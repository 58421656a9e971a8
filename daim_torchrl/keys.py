"""Every nested TensorDict key used by daim-torchrl, declared once.

TorchRL losses declare their keys in ``_AcceptedKeys``; we do the same for the whole package so that no key
string literal appears in two places. Import the names, never re-type the tuples.
"""

from __future__ import annotations

AGENTS = "agents"
ORES = "ores"
TEAM = "team"

# Per agent slot, shape (num_envs, team_size, ...).
OBSERVATION = (AGENTS, "observation")
ACTION = (AGENTS, "action")
AGENT_REWARD = (AGENTS, "reward")
AGENT_CLASS = (AGENTS, "class")
AGENT_POSITION = (AGENTS, "position")
OBSERVATION_RADIUS = (AGENTS, "observation_radius")
#: (num_envs, team_size) float 0/1: whether at the last step the agent stood within ``interaction_radius`` of an
#: ore at a stage its class acts on (after moving, on the stage at the start of the step: where its firing counts
#: towards a transition); 0 at reset. An observation entry the env's state gives, not part of the agent's
#: observation vector.
AGENT_IN_RANGE = (AGENTS, "in_range")
POLICY_ID = (AGENTS, "policy_id")

# Per ore, shape (num_envs, num_ores, ...).
ORE_POSITION = (ORES, "position")
ORE_KIND = (ORES, "kind")
ORE_STAGE = (ORES, "stage")
ORE_VALUE = (ORES, "value")

# Per team (one env index), shape (num_envs, ...).
TEAM_FITNESS = (TEAM, "fitness")
CLASS_FITNESS = (TEAM, "class_fitness")
#: Team reward, the increase of phi this step (B, 1). An observation entry, not a reward key: the env's only
#: reward key is ``AGENT_REWARD``, so that ``env.reward_key`` and TorchRL's multi-agent scripts work.
TEAM_REWARD = (TEAM, "reward")

# Root keys (TorchRL conventions).
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
RESET = "_reset"
NEXT = "next"

#: State keys that ``MiningEnv.reset(td)`` accepts as overrides and that both reset and step return.
STATE_KEYS = (
    AGENT_CLASS,
    AGENT_POSITION,
    OBSERVATION_RADIUS,
    ORE_POSITION,
    ORE_KIND,
    ORE_STAGE,
    ORE_VALUE,
)

# Transition layout of rollout trajectories and replay rows (TorchRL convention: s_t and a_t at the root,
# r_t, s_{t+1} and done under "next"); plus bookkeeping.
NEXT_OBSERVATION = (NEXT, AGENTS, "observation")
NEXT_AGENT_REWARD = (NEXT, AGENTS, "reward")
NEXT_DONE = (NEXT, DONE)
NEXT_TERMINATED = (NEXT, TERMINATED)
#: (..., 1) float: the ore transitions the agent's class took part in at a step (the step's increase of
#: ``("team", "class_fitness")`` at the agent's class), recorded by ``rollout.evaluate_teams`` under "next".
AGENT_TRANSITIONS = (AGENTS, "transitions")
NEXT_TRANSITIONS = (NEXT, *AGENT_TRANSITIONS)
#: (..., 1) float 0/1: ``AGENT_IN_RANGE`` after the step, recorded by ``rollout.evaluate_teams`` under "next".
NEXT_IN_RANGE = (NEXT, *AGENT_IN_RANGE)
VALID = "valid"
POLICY_UID = (AGENTS, "policy_uid")
#: Q(s, a) written by the DDPG critic, (N, 1).
STATE_ACTION_VALUE = (AGENTS, "state_action_value")

# Per team results of ``rollout.evaluate_teams``.
PHI = "phi"
FRAMES = "frames"
DENSE_RETURN = "dense_return"
TRAJECTORIES = "trajectories"
