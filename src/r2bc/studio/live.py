"""One live episode: the shared rollout (r2bc.rollout) with an env of one, stepped one tick at a time.

A tick asks ``Roles`` who acts (the person for the agents they drive, the current policies for the others),
steps the same ``Rollout`` that ``r2bc.collect`` steps, and records who drove each agent and what the policy
would have done. The page draws the world from its state (r2bc.web.world); no pixels are rendered here.
"""

from __future__ import annotations

import math
from typing import Optional

import torch

from r2bc.demonstrators import Demonstrator
from r2bc.policies import Team
from r2bc.rollout import Roles, Rollout
from r2bc.storage.episodes import SOURCES
from r2bc.tasks import Task, make_env

DEMONSTRATOR, POLICY, INTERVENTION = (SOURCES.index(s) for s in ("demonstrator", "policy", "intervention"))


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
        self._delay: list[torch.Tensor] = []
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

    def tick(self, drives: torch.Tensor, keep: Optional[torch.Tensor] = None, source: int = DEMONSTRATOR,
             delay=0) -> float:
        """One control period: ``drives`` [N] the agents the demonstrator drives now, ``keep`` [N] whose labels
        are stored (default: the driven ones), ``delay`` how many ticks ago the state was that the demonstrator
        saw when making the input applied now (one number, or one per agent [N]: several teachers) (r2bc.storage.episodes.aligned_labels). Returns the team reward
        of the step."""
        obs = self.rollout.obs.view(1, 1, self.task.n_agents, -1)
        with torch.no_grad():
            policy = self.team.act(obs)  # what the learned policies do, also where the person drives
        roles = Roles(self.demonstrator, drives=drives.view(1, 1, -1), others=lambda o: policy,
                      keep=None if keep is None else keep.view(1, 1, -1))
        action, label, kept, driven = roles.act(obs, self.rollout.t)
        self._source.append(torch.where(driven[0, 0], source, POLICY))
        self._delay.append(torch.where(driven[0, 0], torch.as_tensor(delay, dtype=torch.long), 0))
        self._policy.append(policy[0, 0])
        self.last_policy_action = policy[0, 0]
        reward = self.rollout.step(action[0], label[0], kept[0], driven[0])
        return float(reward[0])

    def recorded(self):
        """(Episodes [1, 1, ...], source [T, N], policy_action [T, N, A], delay [T, N]) of the steps taken so
        far."""
        T = self.task.horizon
        pad = T - len(self._source)
        N, A = self.task.n_agents, self.task.action_dim
        source = torch.stack(self._source + [torch.full((N,), POLICY)] * pad)
        policy = torch.stack(self._policy + [torch.full((N, A), math.nan)] * pad)
        delay = torch.stack(self._delay + [torch.zeros(N, dtype=torch.long)] * pad)
        return self.rollout.episodes(1), source, policy, delay
