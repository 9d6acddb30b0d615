"""What one evaluation point records, for a sweep's methods (r2bc.experiment.run) and for the turns and teachers
curves (r2bc.experiment.curves) alike: one row per training seed.

- the score: the mean return on the 50 evaluation episodes, normalized by ``ref`` (random 0, expert 1), success
  and the final distance to the goals where the task has them;
- the paper's loss gap (Fig. 3): the policies' MSE on their own demonstrations (kept labels) against their MSE
  to the expert's labels on the states they visit (the episodes are collected with the expert as labeller);
- the covariate shift (r2bc.shift.agent_shifts): for every agent that has demonstrations, the energy distance
  between the states in its buffer and the states it visits as its team acts, with the noise floor from two
  halves of its buffer; the row holds the mean over those agents (``shift``, ``shift_floor``), how many of them
  clear the floor (``shift_above_floor``) of how many were measured (``shift_agents``), and the demonstrations
  each agent has (``taught_per_agent``, space-separated).
"""

from __future__ import annotations

import math

import numpy as np

from r2bc.buffer import Buffers
from r2bc.evaluate import Reference, loss_gap
from r2bc.shift import agent_shifts

#: The columns ``scored_rows`` writes, in order.
SCORE_COLUMNS = ["labelled_steps", "return", "normalized_score", "success", "final_distance", "train_loss",
                 "test_loss", "loss_gap", "shift", "shift_floor", "shift_above_floor", "shift_agents",
                 "taught_per_agent"]


def scored_rows(task, seeds: list[int], act, buffer: Buffers, episodes, ref: Reference) -> list[dict]:
    """One row per training seed (in ``seeds`` order) of the policies ``act`` taught on ``buffer``, scored on
    the evaluation ``episodes`` they were collected in (with the expert as labeller)."""
    labelled = buffer.labelled_steps()
    train_loss, test_loss = loss_gap(act, buffer, episodes)
    shifts = agent_shifts(buffer.obs, buffer.keep, episodes.obs, episodes.alive)
    taught = buffer.keep.any(2).sum(1)  # [S, N] demonstration episodes per agent
    rows = []
    for i in range(len(seeds)):
        ret = episodes.returns[i].mean().item()
        known = [x for x in shifts[i] if x is not None]  # an agent never demonstrated has no taught states
        rows.append({"labelled_steps": int(labelled[i]), "return": ret,
                     "normalized_score": float(ref.normalize(ret)),
                     "success": (episodes.success[i].float().mean().item() if task.has_success
                                 else math.nan),  # n/a: the scenario cannot succeed
                     "final_distance": (episodes.final_distance[i].mean().item()
                                        if episodes.final_distance is not None else math.nan),
                     "train_loss": train_loss[i].item(), "test_loss": test_loss[i].item(),
                     "loss_gap": (test_loss[i] - train_loss[i]).item(),
                     "shift": float(np.mean([x.distance for x in known])) if known else math.nan,
                     "shift_floor": float(np.mean([x.floor for x in known])) if known else math.nan,
                     "shift_above_floor": sum(x.above_floor for x in known), "shift_agents": len(known),
                     "taught_per_agent": " ".join(str(int(c)) for c in taught[i])})
    return rows
