"""One live episode: the shared rollout (r2bc.rollout) with an env of one, stepped one tick at a time.

A tick asks ``Roles`` who acts (the person for the agents they drive, the current policies for the others),
steps the same ``Rollout`` that ``r2bc.collect`` steps, and records who drove each agent and what the policy
would have done. The page draws the world from state: ``geometry`` once per episode (shapes, sizes, colours,
which goal belongs to which agent), ``poses`` every tick (tens of floats). No pixels are rendered here.
"""

from __future__ import annotations

import math
from typing import Optional

import torch

from r2bc.demonstrators import Demonstrator
from r2bc.policies import Team
from r2bc.rollout import Roles, Rollout
from r2bc.studio.storage import SOURCES
from r2bc.tasks import Task, make_env

#: Agent colours on the page, in agent order (colour-blind-safe Okabe-Ito, then more).
PALETTE = [("blue", "#0072B2"), ("orange", "#E69F00"), ("green", "#009E73"), ("pink", "#CC79A7"),
           ("sky blue", "#56B4E9"), ("vermilion", "#D55E00"), ("yellow", "#F0E442"), ("grey", "#999999")]
DEMONSTRATOR, POLICY, INTERVENTION = (SOURCES.index(s) for s in ("demonstrator", "policy", "intervention"))


def agent_colour(i: int) -> tuple[str, str]:
    """(name, hex) of agent i's colour: the card says "You control robot 2 (orange)"."""
    return PALETTE[i % len(PALETTE)]


def _hex(color) -> str:
    value = getattr(color, "value", color)
    r, g, b = (float(c) for c in list(value)[:3])
    return "#{:02x}{:02x}{:02x}".format(*(max(0, min(255, round(255 * c))) for c in (r, g, b)))


def geometry(env, task: Task) -> list[dict]:
    """Every entity of the world: name, whether it is an agent (and which), its shape and size in VMAS units,
    its colour, and for goals the agent they belong to."""
    agents = env.world.agents
    owner = {}
    for i, agent in enumerate(agents):
        goal = getattr(agent, "goal", None)
        if goal is not None:
            owner[goal.name] = i
    out = []
    for entity in env.world.entities:
        shape = entity.shape
        kind = type(shape).__name__.lower()
        item = {"name": entity.name, "shape": kind, "collide": bool(entity.collide), "color": _hex(entity.color)}
        if kind == "sphere":
            item["radius"] = float(shape.radius)
        elif kind == "box":
            item["length"], item["width"] = float(shape.length), float(shape.width)
        elif kind == "line":
            item["length"] = float(shape.length)
        if entity in agents:
            item["agent"] = agents.index(entity)
            item["color"] = agent_colour(item["agent"])[1]
        elif entity.name in owner:
            item["goal_of"] = owner[entity.name]
            item["color"] = agent_colour(owner[entity.name])[1]
        out.append(item)
    return out


def poses(env) -> list[list[float]]:
    """[x, y, rotation] of every entity (env of one), in the order of ``geometry``."""
    return [[round(float(e.state.pos[0, 0]), 5), round(float(e.state.pos[0, 1]), 5), round(float(e.state.rot[0, 0]), 5)]
            for e in env.world.entities]


def lidar_rays(task: Task, obs: torch.Tensor, agent: int) -> Optional[list[float]]:
    """Ray lengths of ``agent``'s LiDAR from its observation (navigation: 12 rays, range 0.35), or None."""
    if task.name != "navigation":
        return None
    values = obs[agent, 6:18]
    return [round(float(0.35 - v), 4) for v in values]  # VMAS navigation observes range - distance


class LiveEpisode:
    """One episode of ``task`` from initial-state ``seed``: call ``tick`` once per control period."""

    def __init__(self, task: Task, seed: int, demonstrator: Demonstrator, team: Team, env=None):
        self.task, self.demonstrator, self.team = task, demonstrator, team
        self.env = env if env is not None else make_env(task, 1)
        self.rollout = Rollout(task, self.env, [seed])
        self.seed = seed
        demonstrator.start(torch.tensor([[seed]]))
        N, A = task.n_agents, task.action_dim
        self._source: list[torch.Tensor] = []
        self._policy: list[torch.Tensor] = []
        self.last_policy_action = torch.zeros(N, A)

    @property
    def finished(self) -> bool:
        return self.rollout.finished

    @property
    def t(self) -> int:
        return self.rollout.t

    @property
    def obs(self) -> torch.Tensor:
        """What the agents see now: [N, O]."""
        return self.rollout.obs[0]

    def tick(self, drives: torch.Tensor, keep: Optional[torch.Tensor] = None, source: int = DEMONSTRATOR) -> float:
        """One control period: ``drives`` [N] the agents the demonstrator drives now, ``keep`` [N] whose labels
        are stored (default: the driven ones). Returns the team reward of the step."""
        obs = self.rollout.obs.view(1, 1, self.task.n_agents, -1)
        with torch.no_grad():
            policy = self.team.act(obs)  # what the learned policies do, also where the person drives
        roles = Roles(self.demonstrator, drives=drives.view(1, 1, -1), others=lambda o: policy,
                      keep=None if keep is None else keep.view(1, 1, -1))
        action, label, kept, driven = roles.act(obs, self.rollout.t)
        self._source.append(torch.where(driven[0, 0], source, POLICY))
        self._policy.append(policy[0, 0])
        self.last_policy_action = policy[0, 0]
        reward = self.rollout.step(action[0], label[0], kept[0], driven[0])
        return float(reward[0])

    def recorded(self):
        """(Episodes [1, 1, ...], source [T, N], policy_action [T, N, A]) of the steps taken so far."""
        T = self.task.horizon
        pad = T - len(self._source)
        N, A = self.task.n_agents, self.task.action_dim
        source = torch.stack(self._source + [torch.full((N,), POLICY)] * pad)
        policy = torch.stack(self._policy + [torch.full((N, A), math.nan)] * pad)
        return self.rollout.episodes(1), source, policy
