"""The uncertainty turn rule one live episode at a time: a studio session (``r2bc teach --turns uncertainty``).

The rule is r2bc.turns's, as ``r2bc train --turns uncertainty`` follows it: the first round is round-robin;
every agent's bootstrap ensemble is refit with its policies (the same job of the refit worker, warm-started,
fit index = refits so far, each member on its own share of the demonstrated steps); and each later
demonstration goes to the agent whose ensemble disagrees most on the states of the latest N demonstrations
(ties: round-robin after the agent taught last). A demonstration's robot is chosen once the refit it is due
is in, so it is the robot the batched rule would choose.
"""

from __future__ import annotations

import torch

from r2bc.buffer import Buffers
from r2bc.fit import FitSettings, fit
from r2bc.methods import Context
from r2bc.policies import Team
from r2bc.storage.episodes import StoredEpisode, to_demos
from r2bc.tasks import Task
from r2bc.turns import ENSEMBLE_MEMBERS, bootstrap, disagreement, ensemble_for, most_in_need

UNCERTAINTY = "uncertainty"
SESSION_TURNS = ("round-robin", UNCERTAINTY)
"""The rules a person can be scheduled by (weakest needs an expert's labels on states nobody demonstrated)."""


def session_ensemble(task: Task, seed: int, hidden: tuple) -> Team:
    """A session's bootstrap networks (ENSEMBLE_MEMBERS per agent), initialised as ``r2bc train``'s seed ``seed``."""
    return ensemble_for(Context(task, None, [seed], budget=0, hidden=hidden))


def refit_ensemble(ensemble: Team, buffer: Buffers, seed: int, settings: FitSettings, fit_index: int) -> dict:
    """The ensemble fit on its members' bootstrap shares of ``buffer`` (one seed's), warm-started: its state."""
    fit(ensemble, bootstrap(buffer, [seed], ENSEMBLE_MEMBERS, fit_index), settings, fit_index=fit_index)
    return ensemble.state_dict()


def choose(ensemble: Team, latest: list[StoredEpisode], task: Task, obs_dim: int, last: int) -> tuple[int, list]:
    """(the agent to demonstrate next, every agent's need) on the latest N demonstrations; ``last``: the agent
    taught last."""
    demos = to_demos(latest, task, obs_dim)
    need = disagreement(ensemble, ENSEMBLE_MEMBERS, demos.obs, demos.keep.any(-1))  # [1, N]
    return int(most_in_need(need, torch.tensor([last]))[0]), need[0].tolist()
