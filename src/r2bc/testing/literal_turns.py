"""The uncertainty turn rule written literally: one training seed at a time, one episode at a time.

The yardstick for r2bc.turns.NeedSchedule, as literal_r2bc.py is for Algorithm 1, written from the rule's
description rather than from the schedule: per seed, round 0 demonstrates agents 0..N-1 in turn; then every
policy and every ensemble member is refit after each N demonstrations; before each later demonstration, each
agent's disagreement — the variance over members of its action (unit box), averaged over action elements and
over the steps of the latest N episodes — is computed agent by agent, and the demonstration goes to the agent
that disagrees most (ties: the next after the last one taught).
"""

from __future__ import annotations

import torch

from r2bc.buffer import Buffers
from r2bc.collect import Roles, collect
from r2bc.fit import FitSettings, fit
from r2bc.policies import DECENTRALIZED, HIDDEN, Team
from r2bc.tasks import TRAIN_NAMESPACE, Task, episode_seed, make_env
from r2bc.turns import ENSEMBLE_MEMBERS, bootstrap


def literal_uncertainty(task: Task, demonstrator, seed: int, budget: int, hidden=HIDDEN,
                        fit_settings: FitSettings = FitSettings(), members: int = ENSEMBLE_MEMBERS) -> dict:
    """Returns {"demos": Buffers of this seed, "chosen": [agent of each demonstration]}."""
    N = task.n_agents
    team = Team.for_task(task, DECENTRALIZED, [seed], hidden)
    ensemble = [Team.for_task(task, DECENTRALIZED, [1_000_003 * (m + 1) + seed], hidden) for m in range(members)]
    demos = Buffers.empty(1, task.horizon, N, team.O, task.action_dim)
    env = make_env(task, 1)
    chosen, fits = [], 0

    def demonstrate(agent: int) -> None:
        nonlocal demos
        drives = torch.zeros(1, 1, N, dtype=torch.bool)
        drives[..., agent] = True
        seeds = torch.tensor([[episode_seed(TRAIN_NAMESPACE, seed, demos.n_episodes)]])
        demos = demos.add(collect(task, seeds, Roles(demonstrator, drives=drives, others=team.act), env=env))
        chosen.append(agent)

    def refit() -> None:
        nonlocal fits
        fit(team, demos, fit_settings, fit_index=fits)
        shares = bootstrap(demos, [seed], members, fits)
        for m, member in enumerate(ensemble):
            fit(member, Buffers(shares.obs[m : m + 1], shares.label[m : m + 1], shares.keep[m : m + 1]),
                fit_settings, fit_index=fits)
        fits += 1

    for agent in range(N):
        demonstrate(agent)
    refit()
    while demos.n_episodes < budget:
        latest = demos.obs[0, -N:]  # [N episodes, T, agents, O]
        happened = demos.keep[0, -N:].any(-1)  # the demonstrated agent is kept exactly while alive
        need = []
        for agent in range(N):
            states = latest[:, :, agent][happened]  # [steps, O]
            actions = []
            for member in ensemble:
                obs = torch.zeros(1, len(states), N, team.O)
                obs[0, :, agent] = states
                actions.append(member.to_unit(member.act(obs))[0, :, agent])
            need.append(torch.stack(actions).var(0, unbiased=False).mean().item())
        last = chosen[-1]
        order = [(last + 1 + i) % N for i in range(N)]
        demonstrate(max(order, key=lambda a: (need[a], -order.index(a))))
        if demos.n_episodes % N == 0:
            refit()
    return {"demos": demos, "chosen": chosen}
