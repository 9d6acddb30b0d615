"""Labels aligned to what the person saw, against labels as applied: the same demonstrations, fit both ways.

    python benchmarks/label_alignment.py [--tasks navigation transport] [--seeds 5] [--budget 48]
                                         [--reaction 0.2] [--link 0.4] [--out results/label-alignment]

A person reacts ``--reaction`` seconds after what they see, and their link adds ``--link`` seconds of round
trip (the state reaches the page late, the input reaches the studio late). The studio can measure only the
link's part: each input names the tick the page showed (r2bc.storage.episodes.aligned_labels). So:

1. ``r2bc train --method r2bc --reaction-delay (reaction + link)`` demonstrates with a simulated person whose
   applied input at step t answers the state of step t - (reaction + link) / dt (a run folder per task, which
   resumes). Its labels are what the studio stored before labels were aligned: the input as applied.
2. The run's final buffers, every seed's: the same demonstrations, labelled two ways — *as applied* (obs of step
   t with the input applied at t) and *aligned* by the link's ticks (``aligned_labels`` with delay = link / dt
   on every demonstrated step: obs of step s with the input made while the page showed s) — and each fit from
   the same fresh policies with the same fit settings (r2bc.fit), then scored on the 50 evaluation episodes.
3. ``summary.md``: the normalized score both ways per task (mean ± sd over seeds), the paired difference
   (aligned - as applied; a paired t-test over seeds, Holm over the tasks) and each labelling's error against the
   undelayed expert in the same states (stick units); whichever way it falls.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def run_folder(task: str, args, out: Path) -> Path:
    folder = out / task
    delay = args.reaction + args.link
    command = [sys.executable, "-m", "r2bc.cli", "train", "--task", task, "--method", "r2bc", "--budget",
               str(args.budget), "--eval-every", str(args.budget), "--seeds", str(args.seeds), "--reaction-delay",
               f"{delay:g}", "--out", str(folder), "--quiet"]
    print("$ r2bc " + " ".join(command[3:]), flush=True)
    done = subprocess.run(command)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command[3:])} failed ({done.returncode})")
    return folder


def aligned(buffer, link_ticks: int):
    """The buffer with every demonstrated step's label replaced by the one made while its state was shown."""
    import torch

    from r2bc.buffer import Buffers
    from r2bc.storage.episodes import aligned_labels

    S, E, T, N, _ = buffer.label.shape
    label = buffer.label.clone()
    for s in range(S):
        for e in range(E):
            driven = buffer.keep[s, e]
            delay = torch.where(driven, link_ticks, 0)
            label[s, e] = aligned_labels(buffer.label[s, e], delay, driven)
    return Buffers(buffer.obs, label, buffer.keep)


def measure(task_name: str, folder: Path, link_ticks: int) -> list[dict]:
    import torch

    from r2bc.evaluate import cached_reference, evaluate
    from r2bc.experts import expert_path, load_expert
    from r2bc.fit import FitSettings, fit
    from r2bc.methods import MethodState
    from r2bc.policies import DECENTRALIZED, Team
    from r2bc.tasks import get_task, observation_size

    task = get_task(task_name)
    config = json.loads((folder / "config.json").read_text())["config"]
    state = MethodState.from_dict(torch.load(folder / "r2bc" / "state.pt", weights_only=True))
    expert = load_expert(task, obs_dim=observation_size(task))
    ref = cached_reference(task, expert, expert_path(task))
    seeds = list(range(config["seeds"]))  # the run's training seeds 0..S-1
    rows = []
    for labelling, buffer in (("as applied", state.buffer), ("aligned", aligned(state.buffer, link_ticks))):
        team = Team.for_task(task, DECENTRALIZED, seeds, tuple(config["hidden"]))
        fit(team, buffer, FitSettings(**config["fit"]))
        episodes = evaluate(task, team.act, len(seeds))
        keep = buffer.keep
        with torch.no_grad():
            truth = task.to_unit(expert(buffer.obs[keep]))
        label_error = ((task.to_unit(buffer.label[keep]) - truth) ** 2).mean().item()
        for i, seed in enumerate(seeds):
            ret = episodes.returns[i].mean().item()
            rows.append({"task": task_name, "labelling": labelling, "seed": seed, "return": ret,
                         "normalized_score": float(ref.normalize(ret)), "label_error": label_error,
                         "success": episodes.success[i].float().mean().item()})
    return rows


def summarize(rows, args, minutes: float) -> str:
    import pandas as pd
    from scipy import stats as st

    from r2bc.stats import holm

    frame = pd.DataFrame(rows)
    link_ticks = round(args.link / 0.1)  # both tasks act every 0.1 s
    lines = ["# Labels aligned to what the person saw, against labels as applied", "",
             f"Made by `python benchmarks/label_alignment.py --tasks {' '.join(args.tasks)} --seeds {args.seeds} "
             f"--budget {args.budget} --reaction {args.reaction:g} --link {args.link:g}` in {minutes:.0f} min. A "
             f"simulated person (the task's expert) answering each state {args.reaction:g} s late, over a link with "
             f"{args.link:g} s of round trip: the applied input at step t answers the state of step "
             f"t - {round((args.reaction + args.link) / 0.1)}. The same R2BC demonstrations ({args.budget} per seed, "
             f"{args.seeds} seeds) fit twice from the same fresh policies: labels as applied, and aligned by the "
             f"link's {link_ticks} ticks (what the studio measures; the person's own {args.reaction:g} s remain).", "",
             "| task | labelling | normalized score (mean ± sd) | success | label error vs the expert |",
             "|---|---|---|---|---|"]
    tests = []
    for task, g in frame.groupby("task", sort=False):
        for labelling in ("as applied", "aligned"):
            h = g[g.labelling == labelling]
            lines.append(f"| {task} | {labelling} | {h.normalized_score.mean():.3f} ± {h.normalized_score.std():.3f} "
                         f"| {h.success.mean():.2f} | {h.label_error.iloc[0]:.4f} |")
        a = g[g.labelling == "aligned"].sort_values("seed").normalized_score.to_numpy()
        b = g[g.labelling == "as applied"].sort_values("seed").normalized_score.to_numpy()
        d = a - b
        p = st.ttest_rel(a, b).pvalue if len(d) >= 2 and np.any(d != d[0]) else float("nan")
        tests.append({"task": task, "difference": d.mean(), "sd": d.std(ddof=1) if len(d) > 1 else float("nan"),
                      "p": p, "wins": int((d > 0).sum()), "n": len(d)})
    adjusted = holm(np.array([t["p"] for t in tests]))
    lines += ["", "Aligned minus as applied, paired by seed (the same demonstrations); p: paired t-test, Holm over "
              "the tasks:", "", "| task | difference (mean ± sd) | seeds where aligned is higher | p (Holm) | verdict |",
              "|---|---|---|---|---|"]
    for t, p in zip(tests, adjusted):
        verdict = ("inconclusive" if not p < 0.05 else "aligned better" if t["difference"] > 0 else "as applied better")
        lines.append(f"| {t['task']} | {t['difference']:+.3f} ± {t['sd']:.3f} | {t['wins']} of {t['n']} | {p:.3f} | "
                     f"{verdict} |")
    lines += ["", "Label error: mean squared difference, in stick units, between each demonstrated step's label and "
              "what the undelayed expert does in that step's state (all seeds)."]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["navigation", "transport"])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--budget", type=int, default=48)
    parser.add_argument("--reaction", type=float, default=0.2)
    parser.add_argument("--link", type=float, default=0.4)
    parser.add_argument("--out", default="results/label-alignment")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from r2bc.storage.stamps import PendingStamp, script_command

    # `r2bc train` subprocesses, then refits and scores here: the code of both, read now
    stamp = PendingStamp(script_command(), ("r2bc.experiment.run", "r2bc.storage.episodes", "r2bc.stats"))
    started = time.monotonic()
    rows = []
    for task in args.tasks:
        folder = run_folder(task, args, out)
        from r2bc.tasks import get_task

        rows += measure(task, folder, round(args.link / get_task(task).dt))
        print(f"{task}: measured", flush=True)
    import pandas as pd

    pd.DataFrame(rows).to_csv(out / "results.csv", index=False)
    text = summarize(rows, args, (time.monotonic() - started) / 60)
    (out / "summary.md").write_text(text)
    stamp.write(out)  # the code these numbers came from
    print(text)


if __name__ == "__main__":
    main()
