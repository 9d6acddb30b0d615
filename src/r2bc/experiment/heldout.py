"""The held-out evaluation beside the paper's: the final policies on 200 episodes from another namespace.

The paper scores every method on 50 fixed evaluation episodes. Fifty episodes of a task like transport carry
about ±0.07 of sampling error, shared by every method and seed (they are the same 50), so a ranking can rest on
which 50 were drawn. At the final budget every run also scores its policies on ``N_HELDOUT_EPISODES`` episodes
of ``HELDOUT_NAMESPACE`` (one batched rollout, normalized by random and the expert on those same episodes), and
keeps each episode's score on both sets, so a report can put an interval on each column that counts the
episodes as the sample they are.

Files (run folder):
    heldout_reference.json           random, the expert and standing still on the held-out episodes
    <method>/final_episodes.parquet  EPISODE_COLUMNS: each seed's score on each episode of both sets
    final_episodes.parquet           every method's (a sweep folder gathers every task's)
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from r2bc.engine import Collect
from r2bc.evaluate import N_HELDOUT_EPISODES, Reference, cached_reference, evaluation
from r2bc.stats import resampled_means
from r2bc.storage.files import atomic_write, write_json
from r2bc.tasks import HELDOUT_NAMESPACE

EPISODE_COLUMNS = ["task", "method", "seed", "demos", "episodes", "episode", "return", "normalized_score"]
PAPER, HELDOUT = "paper", "heldout"
FILE = "final_episodes.parquet"
RESAMPLES = 2000
TIE = 0.005
"""Rank flips where both sets put two methods closer than this are ties, not flips: left out."""


def reference_of(folder: Path, task, expert, expert_file: Path, device: str = "cpu") -> Reference:
    """The held-out reference of a run folder: taken, when its first method ends, from the expert's
    (r2bc.evaluate.cached_reference), then read back."""
    path = Path(folder) / "heldout_reference.json"
    if path.exists():
        return Reference(**json.loads(path.read_text()))
    ref = cached_reference(task, expert, expert_file, heldout=True, device=device)
    write_json(path, asdict(ref))
    return ref


def score_final(ctx, team):
    """Returns of the final policies on the held-out episodes, every training seed at once: [seeds, 200] (a
    generator of r2bc.engine: it asks for the episodes)."""
    seeds, roles = evaluation(ctx.task, team.act, len(ctx.seeds), HELDOUT_NAMESPACE, episodes=N_HELDOUT_EPISODES)
    run = yield Collect(seeds, roles, phase="evaluation")
    return run.returns


def row_columns(heldout_returns: torch.Tensor, ref: Reference) -> list[dict]:
    """Each seed's mean held-out return and score, for its row of results.csv."""
    means = heldout_returns.mean(1)
    return [{"heldout_return": m.item(), "heldout_score": float(ref.normalize(m.item()))} for m in means]


def episode_table(task: str, method: str, seeds: list[int], demos: int, returns: dict, refs: dict) -> pd.DataFrame:
    """EPISODE_COLUMNS for ``returns`` = {PAPER: [S, 50], HELDOUT: [S, 200]} normalized by ``refs`` (same keys)."""
    parts = []
    for which, values in returns.items():
        values = values.numpy()
        s, e = values.shape
        parts.append(pd.DataFrame({
            "task": task, "method": method, "seed": np.repeat(seeds, e), "demos": demos, "episodes": which,
            "episode": np.tile(np.arange(e), s), "return": values.ravel(),
            "normalized_score": refs[which].normalize(values.ravel())}))
    return pd.concat(parts, ignore_index=True)[EPISODE_COLUMNS]


def write_table(path: Path, table: pd.DataFrame) -> None:
    atomic_write(Path(path), lambda p: table.to_parquet(p, index=False))


def gather(files: list[Path], into: Path) -> None:
    """One table of every file's episodes (a run folder's methods, a sweep's tasks)."""
    files = [f for f in files if Path(f).exists()]
    if files:
        write_table(into, pd.concat([pd.read_parquet(f) for f in files], ignore_index=True))


# ---- the report's section -------------------------------------------------------------------------------------

def _matrix(group: pd.DataFrame, which: str) -> np.ndarray:
    """Scores [seeds, episodes] of one set."""
    part = group[group["episodes"] == which]
    return part.pivot(index="seed", columns="episode", values="normalized_score").to_numpy()


def compare(group: pd.DataFrame, rng: np.random.Generator) -> dict:
    """Both columns with 95% intervals (seeds and episodes resampled, seeds paired across the two sets), their
    difference and whether it excludes zero."""
    paper, held = _matrix(group, PAPER), _matrix(group, HELDOUT)
    seeds = rng.integers(0, paper.shape[0], (RESAMPLES, paper.shape[0]))  # paired: the same policies on both sets
    episodes = lambda m: rng.integers(0, m.shape[1], (RESAMPLES, m.shape[1]))  # shared by every seed
    a, b = resampled_means(paper, seeds, episodes(paper)), resampled_means(held, seeds, episodes(held))
    interval = lambda x: tuple(np.percentile(x, [2.5, 97.5]))
    diff = interval(b - a)
    return {"paper": paper.mean(), "paper_ci": interval(a), "heldout": held.mean(), "heldout_ci": interval(b),
            "difference": held.mean() - paper.mean(), "difference_ci": diff, "disagree": diff[0] > 0 or diff[1] < 0}


def report_lines(table: pd.DataFrame, seed: int = 0) -> list[str]:
    """The report's held-out section: each task and method at its final budget on both sets, and where the two
    disagree beyond their intervals, or rank two methods the other way round, says so."""
    rng = np.random.default_rng(seed)
    lines = ["## The paper's 50 episodes and 200 held-out ones", "",
             f"The final policies of every run on the paper's 50 evaluation episodes and on {N_HELDOUT_EPISODES} "
             "held-out episodes from another seed namespace, each normalized by random and the expert on its own "
             "episodes. Intervals: 95%, resampling the training seeds and the episodes (the same episodes for every "
             f"seed, as they are shared; {RESAMPLES} resamples); the difference pairs the seeds.", "",
             "| task | method | paper's 50 | held-out 200 | held-out − paper | |", "|---|---|---|---|---|---|"]
    notes, results = [], {}
    for (task, method), group in table.groupby(["task", "method"], sort=False):
        c = results[(task, method)] = compare(group, rng)
        fmt = lambda m, ci: f"{m:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"
        lines.append(f"| {task} | {method} | {fmt(c['paper'], c['paper_ci'])} | {fmt(c['heldout'], c['heldout_ci'])} "
                     f"| {c['difference']:+.3f} [{c['difference_ci'][0]:+.3f}, {c['difference_ci'][1]:+.3f}] | "
                     f"{'**disagree**' if c['disagree'] else 'agree'} |")
    for task in dict.fromkeys(table["task"]):
        names = [m for (t, m) in results if t == task]
        for i, m in enumerate(names):
            for n in names[i + 1:]:
                p, h = (results[(task, m)][k] - results[(task, n)][k] for k in ("paper", "heldout"))
                if p * h < 0 and max(abs(p), abs(h)) >= TIE:
                    first, second = (m, n) if p > 0 else (n, m)
                    notes.append(f"- {task}: {first} above {second} by {abs(p):.3f} on the paper's 50 episodes, "
                                 f"below it by {abs(h):.3f} on the held-out {N_HELDOUT_EPISODES}.")
    disagree = [f"{t} {m}" for (t, m), c in results.items() if c["disagree"]]
    lines += ["", "Where the two sets disagree beyond the interval of their difference: "
              + (", ".join(disagree) if disagree else "nowhere") + "."]
    lines += ["", f"Pairs of methods the two sets rank the other way round (where either set puts them {TIE} or "
              "more apart):" if notes else "No pair of methods is ranked the other way round by the held-out "
              f"episodes (where either set puts them {TIE} or more apart).", *notes, ""]
    return lines
