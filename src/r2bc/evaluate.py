"""The paper's evaluation protocol (section V-A): 50 fixed evaluation episodes, mean return, normalized score.

The 50 evaluation episodes are the same for every method, every training seed and every run: episode e starts
from the initial state drawn from ``episode_seed(EVAL_NAMESPACE, 0, e)``, which depends on nothing else (not the
batch size, not what ran before in the process). They are run as one batched rollout, for all training seeds at
once. Normalized score = (return - random) / (expert - random), both measured on those same 50 episodes; the
random policy's return is averaged over ``RANDOM_STREAMS`` action streams (on navigation one stream alone varies
by about ±0.2).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from r2bc.collect import Actor, Episodes, Roles, collect, random_actor
from r2bc.demonstrators import Demonstrator
from r2bc.tasks import EVAL_NAMESPACE, Task, episode_seed

N_EVAL_EPISODES = 50
RANDOM_STREAMS = 8


def eval_seeds(n: int = N_EVAL_EPISODES, namespace: int = EVAL_NAMESPACE) -> torch.Tensor:
    """The initial-state seeds of the n fixed evaluation episodes [n]."""
    return torch.tensor([episode_seed(namespace, 0, e) for e in range(n)], dtype=torch.long)


def evaluate(task: Task, actor: Actor, groups: int = 1, namespace: int = EVAL_NAMESPACE,
             labeller: Demonstrator | None = None, probe=None, device: str = "cpu") -> Episodes:
    """Run ``actor`` on the 50 evaluation episodes for each of ``groups`` groups (e.g. training seeds) at once.

    actor: obs [groups, 50, N, O] -> actions [groups, 50, N, A]. ``labeller``: a demonstrator that labels
    every visited state (for the loss gap) without driving. ``device``: where VMAS simulates. Returns the
    Episodes [groups, 50, ...].
    """
    seeds = eval_seeds(namespace=namespace).expand(groups, -1)
    roles = actor
    if labeller is not None:
        nobody = torch.zeros(groups, len(seeds[0]), task.n_agents, dtype=torch.bool)
        roles = Roles(labeller, drives=nobody, others=actor, relabel=True)
    return collect(task, seeds, roles, probe=probe, device=device)


@dataclass(frozen=True)
class Reference:
    """The two ends of the normalized score on the evaluation episodes of one task."""

    random_return: float
    expert_return: float
    random_success: float
    expert_success: float

    def normalize(self, returns: torch.Tensor | float):
        return (returns - self.random_return) / (self.expert_return - self.random_return)


def random_return(task: Task, namespace: int = EVAL_NAMESPACE, streams: int = RANDOM_STREAMS,
                  device: str = "cpu") -> tuple[float, float]:
    """Mean return and success rate of uniform random actions, averaged over ``streams`` action streams."""
    generator = torch.Generator().manual_seed(12345)
    episodes = evaluate(task, random_actor(task, generator), groups=streams, namespace=namespace, device=device)
    return episodes.returns.mean().item(), episodes.success.float().mean().item()


def reference(task: Task, expert: Actor, namespace: int = EVAL_NAMESPACE, device: str = "cpu") -> Reference:
    """Measure the random policy and the expert on the evaluation episodes."""
    rand_ret, rand_succ = random_return(task, namespace, device=device)
    ep = evaluate(task, expert, namespace=namespace, device=device)
    return Reference(rand_ret, ep.returns.mean().item(), rand_succ, ep.success.float().mean().item())
