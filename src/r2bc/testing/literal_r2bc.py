"""Algorithm 1 written literally: one training seed at a time, one episode at a time.

This is the yardstick for the batched implementation (r2bc.methods): tests check that both give the same
buffers for a fixed seed, and benchmarks/speed.py times one against the other. It is a test's reference, not
part of the package, and written from the paper's pseudocode on purpose, not from r2bc.methods.Schedule.
Per seed: for each round, for each agent i in turn, one episode (an env of one) in which the expert drives i
and the current policies drive the others; after every k-th round the seed's N policies are refit; at every
evaluation point the 50 evaluation episodes are run one by one.
"""

from __future__ import annotations

import torch

from r2bc.buffer import Buffers
from r2bc.collect import Roles, collect
from r2bc.evaluate import eval_seeds
from r2bc.fit import FitSettings, fit
from r2bc.policies import DECENTRALIZED, HIDDEN, Team
from r2bc.tasks import TRAIN_NAMESPACE, Task, episode_seed, make_env


def literal_r2bc(task: Task, demonstrator, seed: int, budget: int, k: int = 1, hidden=HIDDEN,
                 fit_settings: FitSettings = FitSettings(), eval_points=()) -> dict:
    """Returns {"demos": Buffers of this seed, "team": Team, "returns": {demos: [50 returns]}}."""
    N = task.n_agents
    team = Team.for_task(task, DECENTRALIZED, [seed], hidden)
    demos = Buffers.empty(1, task.horizon, N, team.O, task.action_dim)
    env = make_env(task, 1)
    returns, fits = {}, 0
    for c in range(budget // N):
        for i in range(N):
            demonstrated = torch.zeros(1, 1, N, dtype=torch.bool)
            demonstrated[..., i] = True
            seeds = torch.tensor([[episode_seed(TRAIN_NAMESPACE, seed, c * N + i)]])
            episode = collect(task, seeds, Roles(demonstrator, drives=demonstrated, others=team.act), env=env)
            demos = demos.add(episode)
        if c % k == 0:
            fit(team, demos, fit_settings, fit_index=fits)
            fits += 1
        if (c + 1) * N in eval_points:
            returns[(c + 1) * N] = [
                collect(task, s.view(1, 1), team.act, env=env).returns.item() for s in eval_seeds()
            ]
    return {"demos": demos, "team": team, "returns": returns}
