"""The paper's evaluation protocol (section V-A): 50 fixed evaluation episodes, mean return, normalized score.

The 50 evaluation episodes are the same for every method, every training seed and every run: episode e starts
from the initial state drawn from ``episode_seed(EVAL_NAMESPACE, 0, e)``, which depends on nothing else (not the
batch size, not what ran before in the process). They are run as one batched rollout, for all training seeds at
once. Normalized score = (return - random) / (expert - random), both measured on those same 50 episodes; the
random policy's return is averaged over ``RANDOM_STREAMS`` action streams (on navigation one stream alone varies
by about ±0.2).

Beside them, every report scores the final policies on 200 held-out episodes from another namespace
(``HELDOUT_NAMESPACE``, ``N_HELDOUT_EPISODES``), normalized by random and the expert on those same 200: fifty
episodes of a task like transport carry about ±0.07 of sampling error, which a ranking of methods should survive.
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

import torch

from r2bc.collect import Actor, Episodes, Roles, collect, random_actor
from r2bc.demonstrators import Demonstrator
from r2bc.storage.files import write_json
from r2bc.tasks import EVAL_NAMESPACE, HELDOUT_NAMESPACE, Task, episode_seed

N_EVAL_EPISODES = 50
N_HELDOUT_EPISODES = 200
RANDOM_STREAMS = 8


def eval_seeds(n: int = N_EVAL_EPISODES, namespace: int = EVAL_NAMESPACE) -> torch.Tensor:
    """The initial-state seeds of the n fixed evaluation episodes [n]."""
    return torch.tensor([episode_seed(namespace, 0, e) for e in range(n)], dtype=torch.long)


def evaluate(task: Task, actor: Actor, groups: int = 1, namespace: int = EVAL_NAMESPACE,
             labeller: Demonstrator | None = None, probe=None, device: str = "cpu",
             episodes: int = N_EVAL_EPISODES) -> Episodes:
    """Run ``actor`` on the 50 evaluation episodes for each of ``groups`` groups (e.g. training seeds) at once.

    actor: obs [groups, 50, N, O] -> actions [groups, 50, N, A]. ``labeller``: a demonstrator that labels
    every visited state (for the loss gap) without driving. ``device``: where VMAS simulates. Returns the
    Episodes [groups, 50, ...]. ``episodes``: how many of the namespace's episodes (the held-out set: 200).
    """
    seeds, roles = evaluation(task, actor, groups, namespace, labeller, episodes)
    return collect(task, seeds, roles, probe=probe, device=device)


def evaluation(task: Task, actor: Actor, groups: int = 1, namespace: int = EVAL_NAMESPACE,
               labeller: Demonstrator | None = None, episodes: int = N_EVAL_EPISODES) -> tuple:
    """What ``evaluate`` runs: (seeds [groups, episodes], roles), for a batch that holds other episodes too."""
    seeds = eval_seeds(episodes, namespace).expand(groups, -1)
    roles = actor
    if labeller is not None:
        nobody = torch.zeros(groups, len(seeds[0]), task.n_agents, dtype=torch.bool)
        roles = Roles(labeller, drives=nobody, others=actor, relabel=True)
    return seeds, roles


@dataclass(frozen=True)
class Reference:
    """The two ends of the normalized score on the evaluation episodes of one task, and standing still beside
    them (a reference the expert must beat too)."""

    random_return: float
    expert_return: float
    random_success: float
    expert_success: float
    still_return: Optional[float] = None
    """every agent's action zero (clamped into the bounds): standing still; None in folders made before 0.4.1"""

    def normalize(self, returns: torch.Tensor | float):
        """(return - random) / (expert - random); NaN (shown as n/a) where the expert returns what random does
        (a scenario whose reward is always 0, as VMAS's diff_drive): there is no scale to score on."""
        span = self.expert_return - self.random_return
        return (returns - self.random_return) / span if span != 0 else returns * float("nan")

    def weak_expert(self) -> Optional[str]:
        """Why a score against this expert would mislead (it is no better than random or standing still), or None."""
        return weakness(self.expert_return, self.random_return, self.still_return)


def weakness(expert: float, random: float, still: Optional[float]) -> Optional[str]:
    worse = [f"random ({random:.3f})"] if expert <= random else []
    if still is not None and expert <= still:
        worse.append(f"standing still ({still:.3f})")
    if not worse:
        return None
    if expert == random and (still is None or expert == still):
        return (f"the expert, random and standing still all return {expert:.3f} on the 50 evaluation episodes (a "
                f"reward that never changes?): no normalized score can be made against it")
    return (f"the expert returns {expert:.3f} on the 50 evaluation episodes, no better than {' or '.join(worse)}: "
            f"a normalized score against it would be upside down")


#: Standing still scoring this much of the expert on a task's normalized scale: the task cannot tell a team
#: that moves well from one that does not move (r2bc.experiment.claims marks its comparisons saturated).
SATURATED = 0.8


def saturation_note(task_name: str, expert: float, random: float, still: Optional[float]) -> Optional[str]:
    """One line where standing still already scores SATURATED or more on the task's normalized scale, else None."""
    if still is None or expert == random:
        return None
    score = (still - random) / (expert - random)
    if score < SATURATED:
        return None
    return (f"{task_name}: standing still already scores {score:.2f} on this task's normalized scale (random 0, the "
            f"expert 1), so a score near 1 here does not show that a team learned anything; judge it by success "
            f"or the final distance too")


class WeakExpert(ValueError):
    """A reference whose expert does not beat random and standing still: one line."""


def refuse_weak_expert(task: Task, why: Optional[str], accept_weak_expert: bool = False) -> None:
    """WeakExpert with ``why`` (Reference.weak_expert, weakness) unless there is none or it is accepted."""
    if why and not accept_weak_expert:
        raise WeakExpert(f"{task.name}: {why}; train a better one (r2bc expert train --task {task.name}) or pass "
                         f"--accept-weak-expert to score against it anyway")


def check_reference(ref: Reference, task: Task, accept_weak_expert: bool = False) -> Reference:
    """``ref`` if its expert beats random and standing still; otherwise WeakExpert (unless accepted)."""
    refuse_weak_expert(task, ref.weak_expert(), accept_weak_expert)
    return ref


def random_return(task: Task, namespace: int = EVAL_NAMESPACE, streams: int = RANDOM_STREAMS,
                  device: str = "cpu", episodes: int = N_EVAL_EPISODES) -> tuple[float, float]:
    """Mean return and success rate of uniform random actions, averaged over ``streams`` action streams."""
    generator = torch.Generator().manual_seed(12345)
    run = evaluate(task, random_actor(task, generator), groups=streams, namespace=namespace, device=device,
                   episodes=episodes)
    return run.returns.mean().item(), run.success.float().mean().item()


def still_actor(task: Task) -> Actor:
    """Every agent's action zero, clamped into the task's bounds: the team stands (or drifts) still."""
    return lambda obs: task.clamp(torch.zeros(*obs.shape[:-1], task.action_dim))


def still_return(task: Task, namespace: int = EVAL_NAMESPACE, device: str = "cpu",
                 episodes: int = N_EVAL_EPISODES) -> float:
    run = evaluate(task, still_actor(task), namespace=namespace, device=device, episodes=episodes)
    return run.returns.mean().item()


def reference(task: Task, expert: Actor, namespace: int = EVAL_NAMESPACE, device: str = "cpu",
              episodes: int = N_EVAL_EPISODES) -> Reference:
    """Measure the random policy, standing still and the expert on the evaluation episodes (or another set)."""
    rand_ret, rand_succ = random_return(task, namespace, device=device, episodes=episodes)
    ep = evaluate(task, expert, namespace=namespace, device=device, episodes=episodes)
    return Reference(rand_ret, ep.returns.mean().item(), rand_succ, ep.success.float().mean().item(),
                     still_return(task, namespace, device=device, episodes=episodes))


def heldout_reference(task: Task, expert: Actor, device: str = "cpu") -> Reference:
    """The reference on the 200 held-out episodes, which normalizes the held-out scores."""
    return reference(task, expert, HELDOUT_NAMESPACE, device, N_HELDOUT_EPISODES)


def _measuring_code_hash() -> str:
    """The source of what measures a reference (resets, rollouts, collection, the expert, scoring, VMAS's
    patches): a change to any of it within a version makes the kept references stale (0.5.0's buzz wire
    reference was measured by a reset that gave copies the wrong seed)."""
    import r2bc.collect
    import r2bc.experts
    import r2bc.rollout
    import r2bc.tasks.envs
    import r2bc.tasks.task

    digest = hashlib.sha256()
    for module in (sys.modules[__name__], r2bc.collect, r2bc.experts, r2bc.rollout, r2bc.tasks.envs,
                   r2bc.tasks.task):
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()


def _reference_cache(task: Task, expert_file: Path, heldout: bool, device: str) -> tuple[Path, str, dict, dict]:
    """(the cache file beside the expert, this reference's key in it, what it keeps now, the stamp it must have)."""
    from r2bc import __version__

    expert_file = Path(expert_file)
    key = f"{task.name}|{device}|{'heldout' if heldout else 'paper'}"
    cache = expert_file.with_name(expert_file.stem + ".references.json")
    stamp = {"r2bc_version": __version__, "expert_sha256": hashlib.sha256(expert_file.read_bytes()).hexdigest(),
             "code_sha256": _measuring_code_hash()}
    try:
        kept = json.loads(cache.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        kept = {}
    if {k: kept.get(k) for k in stamp} != stamp:
        kept = dict(stamp)
    return cache, key, kept, stamp


def kept_reference(task: Task, expert_file: Path, heldout: bool = False, device: str = "cpu") -> Optional[Reference]:
    """The reference ``cached_reference`` kept for this expert, task and code, or None (not measured yet): read
    in milliseconds, so a studio or a study step need not wait for a worker to measure it again."""
    _, key, kept, _ = _reference_cache(task, expert_file, heldout, device)
    return Reference(**kept[key]) if key in kept else None


def cached_reference(task: Task, expert: Actor, expert_file: Path, heldout: bool = False,
                     device: str = "cpu") -> Reference:
    """``reference`` (or ``heldout_reference``) measured once per expert checkpoint: kept beside it, in
    ``<expert>.references.json``, for its weights (by content), this task, device and r2bc version, and read
    back by every run, sweep and studio after. Measured and not kept where that folder cannot be written."""
    cache, key, kept, _ = _reference_cache(task, expert_file, heldout, device)
    if key in kept:
        return Reference(**kept[key])
    ref = heldout_reference(task, expert, device) if heldout else reference(task, expert, device=device)
    try:
        write_json(cache, {**kept, key: asdict(ref)})
    except OSError:
        pass  # a read-only install: measured every time, as before
    return ref


def masked_mse(pred: torch.Tensor, label: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """Per-seed mean squared error over kept agent-steps: [S, K, N, A], keep [S, K, N] -> [S]."""
    err = ((pred - label) ** 2).mean(-1) * keep
    return err.sum((1, 2)) / keep.sum((1, 2)).clamp(min=1)


def loss_gap(act: Actor, buffer, episodes: Episodes) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's loss gap (Fig. 3), per training seed: (train_loss, test_loss) [S]. train_loss: the policies'
    MSE on their own demonstrations (``buffer``, r2bc.buffer.Buffers: kept labels); test_loss: their MSE
    against the expert's labels on the states they visited in ``episodes`` (collected with the expert as
    labeller). loss_gap = test_loss - train_loss: how much worse they imitate where they go than where taught."""
    train = masked_mse(act(buffer.obs.flatten(1, 2)), buffer.label.flatten(1, 2), buffer.keep.flatten(1, 2))
    test = masked_mse(episodes.action.flatten(1, 2), episodes.label.flatten(1, 2), episodes.keep.flatten(1, 2))
    return train, test
