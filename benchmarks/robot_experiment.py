"""The paper's robot experiment (section VI, Fig. 7), in simulation: R2BC vs JBC deployed with 0, 1, 2 takeovers,
over several training seeds.

    python benchmarks/robot_experiment.py [--out results/robot-experiment] [--analyse-only]

Every setting lives in ``OUT/settings.json``, committed before the run (the script writes the defaults there if
the file is missing, and otherwise takes them from it alone): the demonstrations, training seeds, initial
configurations, the simulated person, the sim-to-real perturbations, the takeover budgets and the supervisor's
rule. For each robot task (robot navigation, block pushing):

1. Train R2BC on round-robin demonstrations and JBC on joint demonstrations of the simulated person (the
   shipped expert with a 0.25 s reaction delay and stick noise 0.1; driving all three robots it attends to two
   sticks at a time, shifting every 2 s), ``demos`` demonstrations each as in the paper (240), for ``seeds``
   training seeds in the batched rollout (a run folder that resumes).
2. Export every seed's policies and deploy each through the ``sim`` link (poses only: the deployment estimates
   velocities from them, r2bc.robot.tracking) with the perturbations, from ``configs`` initial configurations
   (the same for both methods and every seed), with 0, 1 and 2 takeovers by the scripted supervisor
   (r2bc.robot.deploy.Supervisor). Each deployment is a line of ``deployments.jsonl`` as soon as it ends; a
   rerun deploys only what is missing.
3. Analyse with the training seed as the unit (each seed's mean over the configurations): Welch's t over the
   seed means per row (task x takeover budget), two-sided, Holm over the table's rows, the verdict from the
   adjusted p (R2BC better, JBC better, or inconclusive); beside it R2BC − JBC with a hierarchical bootstrap
   (training seeds resampled within each method, configurations resampled and shared by both) and its 95%
   interval, the paper's ratio R2BC / JBC with its bootstrap interval where both means are positive (a ratio of
   rewards that can be negative says nothing otherwise), and who gains from takeovers: each method's mean with
   b takeovers minus without (the same seeds' policies on the same configurations), set beside the paper's
   finding; how many configurations carry the
   difference (how many favour each method, and how many of the most favourable ones must be left out before
   the difference is gone); ``summary.md`` with the history of this experiment; ``robot_experiment.png`` (means)
   and ``configurations.png`` (every configuration, every seed).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

DEFAULTS = {
    "tasks": ["robot_navigation", "block_pushing"],
    "methods": ["r2bc", "jbc"],
    "demos": 240,
    "seeds": 10,
    "configs": 20,
    "config_namespace": 6,
    "demonstrator": ["--demonstrator", "expert", "--reaction-delay", "0.25", "--stick-noise", "0.1", "--attention",
                     "2", "--attention-period", "2"],
    "perturbations": {"actuation_noise": 0.1, "actuation_lag": 1, "tracking_noise": 0.005, "dropped_frames": 0.05,
                      "box_drag": 0.35},
    "takeover_budgets": [0, 1, 2],
    "takeover_seconds": 3.0,
    "supervisor": {"window": 3.0, "stuck_below": 0.03, "near_box": 0.25,
                   "rule": "the robot with the least progress over the last 3 s, if below 0.03 m, is driven by the "
                           "task's shipped expert for the takeover's seconds, then a window passes before the "
                           "next; block pushing counts the box's progress for the robots at the box"},
    "bootstrap_resamples": 10000,
}
HISTORY = """## History of this experiment

- 442baa9: the first version of this script, 5 initial configurations, one training seed; its results were not
  committed.
- 876402f: 20 configurations, because a team's return on one configuration swings with whether a collision
  happens in it; in the same commit the block-pushing supervisor began to count the box's progress for the
  robots at the box (before, a robot pushing the box looked stuck). On the first 5 of the 20 configurations,
  block pushing was not significant (one-tailed Welch p = 0.13).
- 1542ca8: the first committed results, 20 configurations, training seed 0: navigation R2BC 0.80 vs JBC -0.74
  (p = 0.029), block pushing 21.75 vs -4.54 (p = 0.019), 0 takeovers.
- 9f79a0d: the same policies deployed again with the pose estimator on the sim link: navigation 0.73 vs -2.14
  (p = 0.096; JBC's mean rests on configuration 18 at -40.85), block pushing 27.79 vs -7.02 (p = 0.004).
- 5 training seeds (r2bc 0.5.0 before issue 27's tracking changes; `results/archive/robot-experiment-5seeds`):
  over methods, R2BC better on both tasks without takeovers by the hierarchical bootstrap; with the training
  seed as the unit and Holm over the table's rows (Welch over the 5 seed means), nothing on navigation held.
- This run: the settings in `settings.json`, written before it, with 10 training seeds; the seed as the unit,
  Holm over the rows, the paper's ratio, and who gains from takeovers.
"""


def r2bc(*args: str) -> str:
    print("$ r2bc " + " ".join(args), flush=True)
    done = subprocess.run([sys.executable, "-m", "r2bc.cli", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(done.stdout + done.stderr)
    return done.stdout


def settings_of(out: Path) -> dict:
    path = out / "settings.json"
    if not path.exists():
        path.write_text(json.dumps(DEFAULTS, indent=1) + "\n")
        print(f"wrote {path}: the settings of this run (commit it before the results)")
    return json.loads(path.read_text())


def train_and_export(s: dict, out: Path) -> list[dict]:
    """Train every task x method over the seeds, export every seed; the final rows of the training runs."""
    import pandas as pd

    trained = []
    for task in s["tasks"]:
        for method in s["methods"]:
            run = out / "runs" / f"{task}-{method}-s{s['seeds']}"
            r2bc("train", "--task", task, "--method", method, "--budget", str(s["demos"]), "--seeds", str(s["seeds"]),
                 "--eval-every", str(s["demos"]), *s["demonstrator"], "--out", str(run), "--quiet")
            for seed in range(s["seeds"]):
                folder = exported(out, task, method, seed)
                if not (folder / "contract.json").exists():
                    r2bc("export", str(run / method), "--seed-index", str(seed), "--out", str(folder))
            rows = pd.read_csv(run / "results.csv")
            trained += rows[rows.demos == rows.demos.max()].to_dict("records")
    return trained


def exported(out: Path, task: str, method: str, seed: int) -> Path:
    return out / "exported" / f"{task}-{method}-seed{seed}"


def deploy_missing(s: dict, out: Path) -> list[dict]:
    """Every (task, method, seed, budget, configuration) not yet in deployments.jsonl, appended as it ends."""
    import torch

    from r2bc.experts import load_expert
    from r2bc.robot.deploy import Supervisor, deploy
    from r2bc.robot.links import Perturbations, SimLink
    from r2bc.robot.runtime import load
    from r2bc.takeovers import TakeoverBudget
    from r2bc.tasks import episode_seed, get_task, observation_size

    path = out / "deployments.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    done = {(r["task"], r["method"], r["seed"], r["interventions"], r["config"]) for r in rows}
    sup = {k: v for k, v in s["supervisor"].items() if k != "rule"}
    with open(path, "a") as log:
        for task_name in s["tasks"]:
            task = get_task(task_name)
            expert = load_expert(task, obs_dim=observation_size(task))
            drive = lambda obs: expert(torch.tensor(obs)).numpy()
            for method in s["methods"]:
                for seed in range(s["seeds"]):
                    controller = None
                    for budget in s["takeover_budgets"]:
                        for c in range(s["configs"]):
                            if (task_name, method, seed, budget, c) in done:
                                continue
                            controller = controller or load(exported(out, task_name, method, seed))
                            link = SimLink(task, episode_seed(s["config_namespace"], 0, c),
                                           Perturbations(**s["perturbations"], seed=c))
                            supervisor = Supervisor(TakeoverBudget(budget, s["takeover_seconds"]), drive, **sup) \
                                if budget else None
                            result = deploy(controller, link, task, task.horizon, supervisor)
                            row = {"task": task_name, "method": method, "seed": seed, "interventions": budget,
                                   "config": c, "reward": result.returns, "used": len(result.takeovers)}
                            log.write(json.dumps(row) + "\n")
                            log.flush()
                            rows.append(row)
                    print(f"deployed {task_name} {method} seed {seed}", flush=True)
    return rows


def rewards(rows: list[dict], task: str, method: str, budget: int, s: dict) -> np.ndarray:
    """Reward [seeds, configurations] of one method at one takeover budget."""
    out = np.full((s["seeds"], s["configs"]), np.nan)
    for r in rows:
        if r["task"] == task and r["method"] == method and r["interventions"] == budget:
            out[r["seed"], r["config"]] = r["reward"]
    return out


def hierarchical_bootstrap(a: np.ndarray, b: np.ndarray, resamples: int, seed: int = 0) -> np.ndarray:
    """Mean of a − b after resampling each method's training seeds (its own) and the configurations (shared,
    paired): [resamples]."""
    from r2bc.stats import resampled_means

    rng = np.random.default_rng(seed)
    S, C = a.shape
    sa, sb = rng.integers(0, S, (resamples, S)), rng.integers(0, S, (resamples, S))
    cs = rng.integers(0, C, (resamples, C))
    return resampled_means(a, sa, cs) - resampled_means(b, sb, cs)


def carried_by(diff: np.ndarray) -> int:
    """How many of the configurations most in favour of the difference's sign must go before it is gone."""
    ordered = np.sort(diff)[::-1] if diff.mean() > 0 else np.sort(diff)
    for k in range(len(diff)):
        rest = ordered[k:]
        if len(rest) == 0 or np.sign(rest.mean()) != np.sign(diff.mean()):
            return k
    return len(diff)


#: The paper's robot results (section VI-E, Fig. 7): R2BC / JBC and the p it reports, per task and takeovers.
PAPER_RATIOS = {("robot_navigation", 0): (3.25, "0.0773"), ("robot_navigation", 1): (3.92, "0.0094"),
                ("robot_navigation", 2): (3.36, "< 0.005"), ("block_pushing", 0): (5.9, "0.0126"),
                ("block_pushing", 1): (5.84, "0.0107"), ("block_pushing", 2): (3.16, "0.0239")}
PAPER_TAKEOVERS = ("supervisor corrections help the performance of both methods, yet slight corrections to R2BC "
                   "policies appear to have a much greater effect on performance compared to equivalent corrections "
                   "in JBC")
ALPHA = 0.05
DEFAULT_OUT = "results/robot-experiment"


def ratio_interval(a: np.ndarray, b: np.ndarray, resamples: int, seed: int = 1) -> tuple:
    """R2BC / JBC of the means and its 95% hierarchical bootstrap interval, or the reason it is not defined."""
    from r2bc.stats import resampled_means

    if a.mean() <= 0 or b.mean() <= 0:
        return None, f"not defined: {'JBC' if b.mean() <= 0 else 'R2BC'}'s mean is {min(a.mean(), b.mean()):.2f} (≤ 0)"
    rng = np.random.default_rng(seed)
    S, C = a.shape
    sa, sb, cs = rng.integers(0, S, (resamples, S)), rng.integers(0, S, (resamples, S)), rng.integers(0, C, (resamples, C))
    ma, mb = resampled_means(a, sa, cs), resampled_means(b, sb, cs)
    ok = mb > 0
    low, high = np.percentile(ma[ok] / mb[ok], [2.5, 97.5])
    share = "" if ok.all() else f"; {1 - ok.mean():.0%} of the resamples had JBC ≤ 0 and are left out"
    return a.mean() / b.mean(), f"{a.mean() / b.mean():.2f}x [{low:.2f}, {high:.2f}]{share}"


def takeover_gains(rows: list[dict], task: str, budget: int, s: dict, seed: int = 2) -> dict:
    """Each method's mean with ``budget`` takeovers minus without — the same seeds' policies on the same
    configurations — with bootstrap resamples of it (each method's seeds resampled, the configurations resampled
    and shared by both): method -> (gain, resamples [R])."""
    from r2bc.stats import resampled_means

    rng = np.random.default_rng(seed)
    R, S, C = s["bootstrap_resamples"], s["seeds"], s["configs"]
    configs = rng.integers(0, C, (R, C))
    out = {}
    for method in ("r2bc", "jbc"):
        d = rewards(rows, task, method, budget, s) - rewards(rows, task, method, 0, s)
        out[method] = (float(d.mean()), resampled_means(d, rng.integers(0, S, (R, S)), configs))
    return out


def analyse(rows: list[dict], s: dict) -> list[dict]:
    from r2bc.stats import holm, welch_p

    out = []
    for task in s["tasks"]:
        for budget in s["takeover_budgets"]:
            a, b = rewards(rows, task, "r2bc", budget, s), rewards(rows, task, "jbc", budget, s)
            if np.isnan(a).any() or np.isnan(b).any():
                continue
            boot = hierarchical_bootstrap(a, b, s["bootstrap_resamples"])
            low, high = np.percentile(boot, [2.5, 97.5])
            per_config = a.mean(0) - b.mean(0)
            ratio, ratio_text = ratio_interval(a, b, s["bootstrap_resamples"])
            out.append({"task": task, "interventions": budget, "r2bc": a.mean(), "jbc": b.mean(),
                        "difference": a.mean() - b.mean(), "low": low, "high": high,
                        "p_welch": welch_p(a.mean(1), b.mean(1), "two-sided"), "ratio": ratio, "ratio_text": ratio_text,
                        "favour_r2bc": int((per_config > 0).sum()), "favour_jbc": int((per_config < 0).sum()),
                        "carried_by": carried_by(per_config),
                        "seed_means_r2bc": a.mean(1).tolist(), "seed_means_jbc": b.mean(1).tolist()})
    for r, p in zip(out, holm([r["p_welch"] for r in out])):
        r["p_holm"] = float(p)
        r["verdict"] = ("R2BC better" if r["difference"] > 0 else "JBC better") if p < ALPHA else "inconclusive"
    return out


def takeover_lines(rows: list[dict], s: dict) -> list[str]:
    """Who gains from takeovers, per task and budget, beside the paper's finding."""
    lines = ["| task | takeovers | R2BC's gain [95%] | JBC's gain [95%] | R2BC's gain − JBC's [95%] | who gains more |",
             "|---|---|---|---|---|---|"]
    for task in s["tasks"]:
        for budget in [b for b in s["takeover_budgets"] if b]:
            g = takeover_gains(rows, task, budget, s)
            diff = g["r2bc"][1] - g["jbc"][1]
            low, high = np.percentile(diff, [2.5, 97.5])
            who = "R2BC" if low > 0 else "JBC" if high < 0 else "neither shown"
            cell = lambda x: f"{x[0]:+.2f} [{np.percentile(x[1], 2.5):+.2f}, {np.percentile(x[1], 97.5):+.2f}]"
            lines.append(f"| {task} | {budget} | {cell(g['r2bc'])} | {cell(g['jbc'])} | "
                         f"{g['r2bc'][0] - g['jbc'][0]:+.2f} [{low:+.2f}, {high:+.2f}] | {who} |")
    return lines


def figures(rows: list[dict], summary: list[dict], s: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(s["tasks"]), figsize=(5 * len(s["tasks"]), 3.8), squeeze=False)
    for ax, task in zip(axes[0], s["tasks"]):
        part = [r for r in summary if r["task"] == task]
        x = np.arange(len(part))
        for shift, method, colour in ((-0.2, "r2bc", "#1f77b4"), (0.2, "jbc", "#d62728")):
            means = [r[method] for r in part]
            ax.bar(x + shift, means, 0.4, color=colour, alpha=0.6, label=method.upper())
            for xi, r in zip(x, part):  # every training seed's mean over the configurations
                ax.scatter(np.full(s["seeds"], xi + shift), r[f"seed_means_{method}"], color=colour, s=12, zorder=3)
        low, high = ax.get_ylim()
        ax.set_ylim(low, high + 0.3 * (high - low))  # room above the bars for the differences
        for xi, r in zip(x, part):
            ax.annotate(f"{r['difference']:+.2f}\n[{r['low']:+.2f}, {r['high']:+.2f}]", (xi, ax.get_ylim()[1]),
                        ha="center", va="top", fontsize=7)
        ax.set_xticks(x, [f"{r['interventions']} takeover" + ("" if r["interventions"] == 1 else "s") for r in part])
        ax.set(title=task.replace("_", " "), ylabel="cumulative reward (30 s)")
        ax.axhline(0, color="k", lw=0.5)
        ax.legend(fontsize=8, loc="lower right")  # the differences are written across the top
    fig.suptitle(f"Mean over {s['seeds']} training seeds x {s['configs']} configurations (dots: each seed); "
                 "R2BC − JBC with its 95% hierarchical bootstrap interval", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "robot_experiment.png", dpi=120)
    plt.close(fig)

    budgets = s["takeover_budgets"]
    fig, axes = plt.subplots(len(budgets), len(s["tasks"]), figsize=(6 * len(s["tasks"]), 2.6 * len(budgets)),
                             squeeze=False)
    configs = np.arange(s["configs"])
    for col, task in enumerate(s["tasks"]):
        for row, budget in enumerate(budgets):
            ax = axes[row, col]
            for shift, method, colour in ((-0.15, "r2bc", "#1f77b4"), (0.15, "jbc", "#d62728")):
                r = rewards(rows, task, method, budget, s)
                for seed in range(s["seeds"]):
                    ax.scatter(configs + shift, r[seed], color=colour, s=6, alpha=0.5)
                ax.plot(configs + shift, np.nanmean(r, 0), "_", color=colour, ms=10, mew=2,
                        label=f"{method.upper()} (bar: mean over seeds)")
            ax.set(title=f"{task.replace('_', ' ')}, {budget} takeover{'' if budget == 1 else 's'}",
                   xlabel="initial configuration", ylabel="reward")
            ax.set_xticks(configs)
            ax.axhline(0, color="k", lw=0.5)
            if row == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "configurations.png", dpi=110)
    plt.close(fig)


def write_summary(rows: list[dict], summary: list[dict], trained: list[dict], s: dict, out: Path,
                  minutes: float) -> str:
    lines = ["| task | takeovers | R2BC | JBC | R2BC − JBC [95% interval] | Welch p (Holm) | verdict | R2BC / JBC "
             "[95%] | the paper: R2BC / JBC (p) | configurations favouring R2BC / JBC | configurations carrying it |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        paper = PAPER_RATIOS.get((r["task"], r["interventions"]))
        lines.append(f"| {r['task']} | {r['interventions']} | {r['r2bc']:.2f} | {r['jbc']:.2f} | "
                     f"{r['difference']:+.2f} [{r['low']:+.2f}, {r['high']:+.2f}] | {r['p_holm']:.3g} | "
                     f"{r['verdict']} | {r['ratio_text']} | {f'{paper[0]}x ({paper[1]})' if paper else '–'} | "
                     f"{r['favour_r2bc']} / {r['favour_jbc']} | {r['carried_by']} |")
    lines += ["", f"Mean cumulative reward over the 30 s horizon, over {s['seeds']} training seeds per method x "
              f"{s['configs']} initial configurations (the same for both), deployed through the sim link with the "
              "sim-to-real perturbations of `settings.json`. The training seed is the unit: Welch's t (two-sided) "
              f"over the {s['seeds']} seed means of each method, Holm over the table's {len(summary)} rows, the "
              f"verdict from the adjusted p at {ALPHA}. The interval of the difference and of the ratio is a "
              f"hierarchical bootstrap ({s['bootstrap_resamples']} resamples: each method's training seeds "
              "resampled, the configurations resampled and shared by both methods); the ratio only where both "
              "means are positive. Configurations carrying it: how many of the configurations most in favour of "
              "the difference must be left out before its sign turns.", "",
              "### Who gains from takeovers", "",
              f"The paper (section VI-E): \"{PAPER_TAKEOVERS}\". Here, each method's mean with the takeovers minus "
              "without (the same seeds' policies on the same configurations; 95% bootstrap intervals, seeds and "
              "configurations resampled):", "", *takeover_lines(rows, s), "",
              "Each training seed's mean over the configurations:", ""]
    for r in summary:
        fmt = lambda v: ", ".join(f"{x:.2f}" for x in v)
        lines.append(f"- {r['task']}, {r['interventions']} takeovers: R2BC {fmt(r['seed_means_r2bc'])}; "
                     f"JBC {fmt(r['seed_means_jbc'])}")
    lines += ["", "The trained policies on r2bc's 50 evaluation episodes (no perturbations, no takeovers; mean over "
              "the training seeds):", "", "| task | method | normalized score | return | success | labelled "
              "agent-steps |", "|---|---|---|---|---|---|"]
    for task in s["tasks"]:
        for method in s["methods"]:
            part = [t for t in trained if t["task"] == task and t["method"] == method]
            mean = lambda k: sum(float(t[k]) for t in part) / len(part)
            lines.append(f"| {task} | {method} | {mean('normalized_score'):.3f} | {mean('return'):.3f} | "
                         f"{mean('success'):.0%} | {mean('labelled_steps'):.0f} |")
    used = {}
    for r in rows:
        if r["interventions"]:
            key = (r["task"], r["method"], r["interventions"])
            used[key] = used.get(key, 0) + r["used"]
    lines += ["", "Takeovers the supervisor made (all seeds and configurations): " + ", ".join(
        f"{t} {m} budget {b}: {n}" for (t, m, b), n in used.items()), "",
        f"Made by `python benchmarks/robot_experiment.py` with `settings.json` in {minutes:.0f} min (training and "
        "deployments that were already there are not redone).", "", HISTORY]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=DEFAULT_OUT)
    parser.add_argument("--analyse-only", action="store_true", help="analyse deployments.jsonl as it is")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    s = settings_of(out)
    from r2bc.storage.stamps import IN_PROGRESS, STAMP, PendingStamp

    # its numbers come from `r2bc train` and `r2bc export` subprocesses and the deployments here: the code of
    # all three, read now (an edit made while it runs is not what made them)
    stamp = PendingStamp("python benchmarks/robot_experiment.py" + (f" --out {args.out}" if args.out != DEFAULT_OUT else ""),
                         ("r2bc.experiment.run", "r2bc.robot.export", "r2bc.robot.deploy", "r2bc.robot.links",
                          "r2bc.robot.runtime", "r2bc.experts", "r2bc.takeovers"))
    started = time.monotonic()
    (out / STAMP).unlink(missing_ok=True)  # its numbers are unpublished until this run ends
    (out / IN_PROGRESS).write_text(f"Being made by `{stamp.command}`; rerun it to resume (trained seeds and finished "
                                   "deployments are kept).\n")
    trained = train_and_export(s, out)
    if args.analyse_only:
        rows = [json.loads(line) for line in (out / "deployments.jsonl").read_text().splitlines()]
    else:
        rows = deploy_missing(s, out)
    timing = out / "timing.json"  # minutes summed over the calls that trained or deployed
    minutes = json.loads(timing.read_text())["minutes"] if timing.exists() else 0.0
    if not args.analyse_only:
        minutes += (time.monotonic() - started) / 60
        timing.write_text(json.dumps({"minutes": round(minutes, 1)}) + "\n")
    summary = analyse(rows, s)
    figures(rows, summary, s, out)
    text = write_summary(rows, summary, trained, s, out, minutes)
    (out / "summary.md").write_text(text)
    print(text)
    if any(math.isnan(r["difference"]) for r in summary):
        raise SystemExit("a difference is NaN: deployments are missing")
    (out / IN_PROGRESS).unlink(missing_ok=True)  # finished: its numbers are published with the stamp
    stamp.write(out)


if __name__ == "__main__":
    main()
