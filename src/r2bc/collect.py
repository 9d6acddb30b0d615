"""The only rollout loop.

Every method of the paper collects data the same way (DESIGN.md): batched episodes in which each agent of each
episode is driven by some policy (demonstrator, learner, zero, random), a labeller says what the demonstrator
would have done, and a keep-mask says which of those labels are stored. Methods differ only in what they pass.

Batch layout used throughout r2bc: episodes are indexed [S, M] — S groups (training seeds, each with its own
learned policies) of M episodes each — and agents by N. A VMAS env of S*M episodes runs them all at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import torch

from vmas.simulator.environment import Environment

from r2bc.tasks import Task, make_env, reset_episodes

#: obs [S, M, N, O] -> actions [S, M, N, A]
Actor = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class Episodes:
    """A batch of recorded episodes. Shapes: S groups, M episodes each, T = horizon steps, N agents.

    obs     [S, M, T, N, O]  each agent's local observation before acting
    action  [S, M, T, N, A]  the action executed
    label   [S, M, T, N, A]  the demonstrator's action in that state (= action where no labeller is given)
    keep    [S, M, T, N]     whether the label is stored: the caller's keep-mask, and only while alive
    alive   [S, M, T]        step t happened before or at the episode's first ``done``
    reward  [S, M, T]        team reward (mean over agents), zero after the first ``done``
    success [S, M]           the task's success condition held at some step up to the first ``done``
    probe   [S, M, T, ...]   what ``collect``'s ``probe`` read from the env before each step (None without one)
    """

    obs: torch.Tensor
    action: torch.Tensor
    label: torch.Tensor
    keep: torch.Tensor
    alive: torch.Tensor
    reward: torch.Tensor
    success: torch.Tensor
    probe: Optional[torch.Tensor] = None

    def __post_init__(self):
        S, M, T, N, _ = self.obs.shape
        expected = {
            "action": (S, M, T, N),
            "label": (S, M, T, N),
            "keep": (S, M, T, N),
            "alive": (S, M, T),
            "reward": (S, M, T),
            "success": (S, M),
        }
        for name, shape in expected.items():
            got = tuple(getattr(self, name).shape)
            if got[: len(shape)] != shape:
                raise ValueError(f"Episodes.{name} has shape {got}, expected leading dims {shape}")

    @property
    def returns(self) -> torch.Tensor:
        """The episode return [S, M] (see r2bc.tasks for its one definition)."""
        return self.reward.sum(-1)

    @property
    def labelled_steps(self) -> torch.Tensor:
        """Labelled agent-steps kept, per group [S]."""
        return self.keep.sum((1, 2, 3))


def collect(
    task: Task,
    seeds: torch.Tensor,
    actor: Actor,
    labeller: Optional[Actor] = None,
    keep: Optional[torch.Tensor] = None,
    env=None,
    probe: Optional[Callable[[Environment], torch.Tensor]] = None,
) -> Episodes:
    """Run S*M episodes of ``task`` as one VMAS batch and record them.

    seeds    [S, M] int: episode (s, m) starts from the initial state drawn from seeds[s, m] (r2bc.tasks.
             reset_episodes), so it does not depend on the batch it runs in.
    actor    obs [S, M, N, O] -> the executed actions [S, M, N, A] (values outside [-1, 1] are clamped).
    labeller obs [S, M, N, O] -> the demonstrator's labels [S, M, N, A]; called on every visited state.
    keep     [S, M, N] bool: which agents' labels are stored (default: all).
    env      an env of S*M episodes from ``make_env`` to reuse (building one costs more than resetting it).
    probe    env -> [S*M, ...]: something to record before each step that the observations do not show (e.g.
             the positions of every entity); zeros after every episode of the batch has ended.
    """
    if seeds.dim() != 2:
        raise ValueError(f"seeds must be [S, M], got shape {tuple(seeds.shape)}")
    S, M = seeds.shape
    N, T = task.n_agents, task.horizon
    if env is None:
        env = make_env(task, S * M)
    elif env.num_envs != S * M:
        raise ValueError(f"env holds {env.num_envs} episodes, seeds ask for {S * M}")
    if keep is None:
        keep = torch.ones(S, M, N, dtype=torch.bool)

    obs_list = reset_episodes(env, seeds.reshape(-1).tolist())
    alive_now = torch.ones(S * M, dtype=torch.bool)
    success = torch.zeros(S * M, dtype=torch.bool)
    rec_obs, rec_act, rec_lab, rec_alive, rec_rew, rec_probe = [], [], [], [], [], []
    with torch.no_grad():
        for _ in range(T):
            obs = torch.stack(obs_list, dim=1).reshape(S, M, N, -1)
            if isinstance(actor, Mixed) and actor.demonstrator is labeller:
                # R2BC's demonstrator is also the labeller: ask it once per step, not twice
                label = labeller(obs)
                action = torch.where(actor.demonstrated[..., None], label, actor.others(obs)).clamp(-1.0, 1.0)
            else:
                action = actor(obs).clamp(-1.0, 1.0)
                label = action if labeller is None else labeller(obs)
            if probe is not None:
                probed = probe(env)
                rec_probe.append(probed.reshape(S, M, *probed.shape[1:]))
            flat_action = action.reshape(S * M, N, -1)
            obs_list, rews, dones, _ = env.step([flat_action[:, i] for i in range(N)])
            team_reward = torch.stack(rews, dim=1).mean(1)
            rec_obs.append(obs)
            rec_act.append(action)
            rec_lab.append(label)
            rec_alive.append(alive_now.clone())
            rec_rew.append(torch.where(alive_now, team_reward, 0.0))
            success |= alive_now & task.success(env.scenario)
            alive_now &= ~dones
            if not alive_now.any():
                # every episode has ended: the remaining steps are all masked, record them as such
                for _ in range(T - len(rec_obs)):
                    rec_obs.append(torch.zeros_like(obs))
                    rec_act.append(torch.zeros_like(action))
                    rec_lab.append(torch.zeros_like(label))
                    rec_alive.append(alive_now.clone())
                    rec_rew.append(torch.zeros_like(team_reward))
                    if probe is not None:
                        rec_probe.append(torch.zeros_like(rec_probe[-1]))
                break

    alive = torch.stack(rec_alive, dim=1).reshape(S, M, T)
    return Episodes(
        obs=torch.stack(rec_obs, dim=2),
        action=torch.stack(rec_act, dim=2),
        label=torch.stack(rec_lab, dim=2),
        keep=keep[:, :, None, :] & alive[..., None],
        alive=alive,
        reward=torch.stack(rec_rew, dim=1).reshape(S, M, T),
        success=success.reshape(S, M),
        probe=torch.stack(rec_probe, dim=2) if probe is not None else None,
    )


@dataclass(frozen=True)
class Mixed:
    """An actor in which ``demonstrator`` drives the agents where ``demonstrated`` [S, M, N] is true and
    ``others`` drives the rest."""

    demonstrated: torch.Tensor
    demonstrator: Actor
    others: Actor

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.where(self.demonstrated[..., None], self.demonstrator(obs), self.others(obs))


def mix(demonstrated: torch.Tensor, demonstrator: Actor, others: Actor) -> Mixed:
    return Mixed(demonstrated, demonstrator, others)


def zero_actor(task: Task) -> Actor:
    """Every agent stands still (the paper's no-op agents)."""
    return lambda obs: torch.zeros(*obs.shape[:-1], task.action_dim)


def random_actor(task: Task, generator: torch.Generator) -> Actor:
    """Uniform random actions in [-1, 1] from ``generator`` (the paper's random agents and the score's 0)."""
    return lambda obs: torch.rand(*obs.shape[:-1], task.action_dim, generator=generator) * 2 - 1
