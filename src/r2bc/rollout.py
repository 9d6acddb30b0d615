"""One step of the batched world at a time: who acts, then act, clamp, step, mask after ``done``, record.

Everything in r2bc that runs episodes goes through here: ``r2bc.collect`` (whole batched episodes, the study)
and the studio's live loop (an env of one, one tick at a time). Two pieces:

``Roles`` answers the three questions every method of the paper asks per agent and per step — who drives it,
who labels it, which labels are kept:

    | method              | demonstrator drives        | others drive        | labels                  |
    |---------------------|----------------------------|---------------------|-------------------------|
    | R2BC                | the agent whose turn it is | learned policies    | that agent's, kept      |
    | offline R2BC        | the agent whose turn it is | zero / random       | that agent's, kept      |
    | JBC, Dec-JBC        | every agent                | -                   | every agent's, kept     |
    | DAgger              | every agent, with prob. b  | the joint policy    | relabelled, all kept    |
    | DART                | every agent, plus noise    | -                   | clean, all kept         |
    | evaluation          | nobody                     | learned policies    | relabelled (loss gap)   |
    | studio, intervening | the robot taken over       | learned policies    | kept while it lasts     |

It asks the demonstrator once per step (a person cannot be asked twice) and uses that answer as both the
executed action and the label of the agents it drives.

``Rollout`` holds B episodes in one VMAS env: it resets each to its seed, steps with the actions of this step,
clamps them to the task's bounds, masks everything after each episode's first ``done`` and records.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Optional

import torch
from vmas.simulator.environment import Environment

from r2bc.data import Episodes
from r2bc.demonstrators import Demonstrator
from r2bc.tasks import Task, goal_distance, reset_episodes
from r2bc.timing import ROLLOUT_SECONDS

#: obs [..., N, O] -> actions [..., N, A]
Actor = Callable[[torch.Tensor], torch.Tensor]


def _at_step(mask: Optional[torch.Tensor], t: int, per_step_dim: int) -> Optional[torch.Tensor]:
    """A mask given per episode [S, M, N] or per step [S, M, T, N]: its value at step t."""
    if mask is None or mask.dim() < per_step_dim:
        return mask
    return mask[:, :, t]


@dataclass(frozen=True)
class Roles:
    """Who drives, who labels and which labels are kept, for each agent of each episode (module docstring).

    demonstrator  asked once per step about the agents it drives (every agent when ``relabel``)
    drives        [S, M, N] or [S, M, T, N] bool: agents the demonstrator drives (default: all of them when
                  there is a demonstrator, none otherwise)
    others        obs [S, M, N, O] -> actions: drives every agent the demonstrator does not
    relabel       the demonstrator labels every agent in every visited state, also those it does not drive
                  (DAgger, DART, the loss gap); needs ``demonstrator.can_relabel``
    keep          [S, M, N] or [S, M, T, N] bool: which labels are stored (default: the driven agents', or
                  every agent's when relabelling or when nobody demonstrates)
    perturb       [S, M, T, N, A]: added to the demonstrator's action where it drives (DART's noise); the
                  label stays the clean action
    """

    demonstrator: Optional[Demonstrator] = None
    drives: Optional[torch.Tensor] = None
    others: Optional[Actor] = None
    relabel: bool = False
    keep: Optional[torch.Tensor] = None
    perturb: Optional[torch.Tensor] = None

    def __post_init__(self):
        if self.relabel and not (self.demonstrator and self.demonstrator.can_relabel):
            name = self.demonstrator.name if self.demonstrator else "no demonstrator"
            raise ValueError(f"relabelling needs a demonstrator that can label any state (can_relabel); "
                             f"{name} cannot")
        if self.demonstrator is None and self.others is None:
            raise ValueError("Roles needs a demonstrator, others, or both")

    def start(self, keys: torch.Tensor) -> None:
        """Episodes with these keys [S, M] (their initial-state seeds) begin."""
        if self.demonstrator is not None:
            self.demonstrator.start(keys)

    def act(self, obs: torch.Tensor, t: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """obs [S, M, N, O] at step t -> (action, label [S, M, N, A], keep, driven [S, M, N])."""
        lead = obs.shape[:-1]
        if self.demonstrator is None:
            driven = torch.zeros(lead, dtype=torch.bool)
        else:
            drives = _at_step(self.drives, t, 4)
            driven = torch.ones(lead, dtype=torch.bool) if drives is None else drives.expand(lead)
        other = None
        if not bool(driven.all()):
            if self.others is None:
                raise ValueError("some agents are driven by nobody: give Roles.others")
            other = self.others(obs)
        if self.demonstrator is None:
            action = label = other
        else:
            answer = self.demonstrator.act(obs, torch.ones_like(driven) if self.relabel else driven)
            executed = answer if self.perturb is None else answer + self.perturb[:, :, t]
            action = executed if other is None else torch.where(driven[..., None], executed, other)
            label = answer if self.relabel else torch.where(driven[..., None], answer, action)
        keep = _at_step(self.keep, t, 4)
        if keep is None:
            keep = torch.ones_like(driven) if (self.relabel or self.demonstrator is None) else driven
        return action, label, keep.expand(lead), driven


class Rollout:
    """B episodes of ``task`` in one VMAS env, stepped one step at a time and recorded.

    seeds [B]: episode b starts from the initial state drawn from seeds[b] (r2bc.tasks.reset_episodes), so it
    does not depend on the batch it runs in. ``obs`` [B, N, O] is what the agents see now.
    """

    def __init__(self, task: Task, env: Environment, seeds, probe: Optional[Callable[[Environment], torch.Tensor]] = None):
        seeds = [int(s) for s in seeds]
        if env.num_envs != len(seeds):
            raise ValueError(f"env holds {env.num_envs} episodes, seeds ask for {len(seeds)}")
        self.task, self.env, self.probe = task, env, probe
        self.obs = torch.stack(reset_episodes(env, seeds), dim=1)
        B = len(seeds)
        self.t = 0
        self.alive = torch.ones(B, dtype=torch.bool)
        self.success = torch.zeros(B, dtype=torch.bool)
        self.final_distance = _cpu(goal_distance(env.scenario))
        self._rec: dict[str, list] = {k: [] for k in ("obs", "action", "label", "keep", "driven", "alive", "reward", "probe")}

    @property
    def finished(self) -> bool:
        """Every episode has reached its first ``done`` or the horizon."""
        return self.t >= self.task.horizon or not bool(self.alive.any())

    def step(self, action: torch.Tensor, label: Optional[torch.Tensor] = None, keep: Optional[torch.Tensor] = None,
             driven: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Apply ``action`` [B, N, A] (clamped to the task's bounds) and record the step. ``label`` defaults to
        the action, ``keep`` [B, N] to every agent, ``driven`` to none. Returns the team reward [B] (zero for
        episodes already over)."""
        if self.finished:
            raise RuntimeError("the episodes are over: start a new Rollout")
        N = self.task.n_agents
        action = self.task.clamp(action)
        label = action if label is None else self.task.clamp(label)
        B = action.shape[0]
        keep = torch.ones(B, N, dtype=torch.bool) if keep is None else keep
        driven = torch.zeros(B, N, dtype=torch.bool) if driven is None else driven
        rec = self._rec
        if self.probe is not None:
            rec["probe"].append(_cpu(self.probe(self.env)))
        rec["obs"].append(self.obs)
        rec["action"].append(action)
        rec["label"].append(label)
        rec["keep"].append(keep & self.alive[:, None])
        rec["driven"].append(driven)
        rec["alive"].append(self.alive.clone())
        device = self.env.device  # VMAS may simulate on a GPU; everything r2bc keeps stays on the CPU
        clock = time.perf_counter()
        obs_list, rews, dones, _ = self.env.step([a.to(device) for a in self.task.env_actions(action)])
        ROLLOUT_SECONDS["vmas stepping"] += time.perf_counter() - clock
        # some scenarios (wheel) give each agent's reward as [B, 1]: flatten to [B] before the team mean
        rewards = torch.stack([r.reshape(-1) for r in rews], dim=1).cpu()
        team_reward = torch.where(self.alive, rewards.mean(1), 0.0)
        rec["reward"].append(team_reward)
        self.success |= self.alive & self.task.success(self.env.scenario).cpu()
        if self.final_distance is not None:  # frozen at the first done, as everything else
            self.final_distance = torch.where(self.alive, goal_distance(self.env.scenario).cpu(), self.final_distance)
        self.alive &= ~dones.cpu()
        self.obs = torch.stack(obs_list, dim=1).cpu()
        self.t += 1
        return team_reward

    def episodes(self, S: int = 1) -> Episodes:
        """What was recorded, as Episodes [S, B/S, T, ...]; steps never taken (every episode had ended) are
        recorded as zeros, not alive, not kept."""
        rec, T = self._rec, self.task.horizon
        B = self.alive.shape[0]
        M = B // S

        def stacked(name, like=None):
            items = rec[name]
            if not items:
                return None
            pad = [torch.zeros_like(items[-1])] * (T - len(items))
            return torch.stack(items + pad, dim=1).reshape(S, M, T, *items[-1].shape[1:])

        if not rec["obs"]:
            raise ValueError("no step was recorded")
        return Episodes(obs=stacked("obs"), action=stacked("action"), label=stacked("label"), keep=stacked("keep"),
                        driven=stacked("driven"), alive=stacked("alive"), reward=stacked("reward"),
                        success=self.success.reshape(S, M), probe=stacked("probe"),
                        final_distance=None if self.final_distance is None else self.final_distance.reshape(S, M))


def _cpu(x: Optional[torch.Tensor]) -> Optional[torch.Tensor]:
    return None if x is None else x.cpu()
