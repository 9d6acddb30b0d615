"""The paper's robot experiment (section VI, Fig. 7), in simulation: R2BC vs JBC deployed with 0, 1, 2 takeovers.

    python benchmarks/robot_experiment.py [--demos 240] [--configs 20] [--out results/robot-experiment]

For each robot task (robot navigation, block pushing):
1. Train R2BC on round-robin demonstrations and JBC on joint demonstrations of the simulated person (the
   shipped expert with a 0.25 s reaction delay and stick noise 0.1; driving all three robots it attends to two
   sticks at a time, shifting every 2 s), ``--demos`` demonstrations each as in the paper (240), in the batched
   rollout (``r2bc train --demonstrator expert --reaction-delay ... --method r2bc`` / ``jbc``).
2. Export both (training seed 0) and deploy each through the ``sim`` link (poses only: the deployment estimates
   velocities from them, r2bc.robot.tracking) with sim-to-real perturbations on
   (10% actuation noise, one period of actuation lag, 5 mm tracking noise, 5% dropped frames, and for the box
   a drag of 0.35 instead of 0.25), from ``--configs`` initial configurations (the same for both methods), with
   0, 1 and 2 takeovers by the scripted supervisor (the robot with the least progress over the last 3 s, driven
   by the expert for 3 s; r2bc.robot.deploy.Supervisor). The paper used 5 configurations; the default is 20,
   because a team's return on one configuration swings with whether a collision happens in it.
3. Report the mean cumulative reward (the task's reward over the horizon: 30 s) +- standard error over the
   configurations, the one-tailed Welch test of R2BC > JBC and the R2BC/JBC ratio, as a table
   (``summary.md``) and a figure (``robot_experiment.png``).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

IMPERFECT = ["--demonstrator", "expert", "--reaction-delay", "0.25", "--stick-noise", "0.1", "--attention", "2",
             "--attention-period", "2"]
TASKS = ("robot_navigation", "block_pushing")


def r2bc(*args: str) -> str:
    print("$ r2bc " + " ".join(args), flush=True)
    done = subprocess.run([sys.executable, "-m", "r2bc.cli", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(done.stdout + done.stderr)
    return done.stdout


def deploy_all(task_name: str, folders: dict, configs: int) -> list[dict]:
    import torch

    from r2bc.experts import load_expert
    from r2bc.robot.deploy import Supervisor, deploy
    from r2bc.robot.links import Perturbations, SimLink
    from r2bc.robot.runtime import load
    from r2bc.takeovers import TakeoverBudget
    from r2bc.tasks import episode_seed, get_task, observation_size

    task = get_task(task_name)
    expert = load_expert(task, obs_dim=observation_size(task))
    drive = lambda obs: expert(torch.tensor(obs)).numpy()
    rows = []
    for method, folder in folders.items():
        controller = load(folder)
        for budget in (0, 1, 2):
            for c in range(configs):
                seed = episode_seed(6, 0, c)  # deployment configurations: their own namespace
                perturb = Perturbations(actuation_noise=0.1, actuation_lag=1, tracking_noise=0.005,
                                        dropped_frames=0.05, box_drag=0.35, seed=c)
                link = SimLink(task, seed, perturb)
                supervisor = Supervisor(TakeoverBudget(budget, 3.0), drive) if budget else None
                result = deploy(controller, link, task, task.horizon, supervisor)
                rows.append({"task": task_name, "method": method, "interventions": budget, "config": c,
                             "reward": result.returns, "used": len(result.takeovers)})
    return rows


def summarize(rows: list[dict]) -> list[dict]:
    from scipy import stats

    out = []
    for task in TASKS:
        for budget in (0, 1, 2):
            pick = lambda m: np.array([r["reward"] for r in rows if r["task"] == task and r["method"] == m
                                       and r["interventions"] == budget])
            a, b = pick("r2bc"), pick("jbc")
            if not len(a):
                continue
            p = stats.ttest_ind(a, b, equal_var=False, alternative="greater").pvalue
            se = lambda x: x.std(ddof=1) / math.sqrt(len(x))
            out.append({"task": task, "interventions": budget, "r2bc": a.mean(), "r2bc_se": se(a), "jbc": b.mean(),
                        "jbc_se": se(b), "p": float(p), "ratio": a.mean() / b.mean() if b.mean() > 0 and a.mean() > 0 else math.nan,
                        "n": len(a)})
    return out


def figure(summary: list[dict], out: Path, configs: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, task in zip(axes, TASKS):
        rows = [r for r in summary if r["task"] == task]
        x = np.arange(len(rows))
        ax.bar(x - 0.2, [r["r2bc"] for r in rows], 0.4, yerr=[r["r2bc_se"] for r in rows], capsize=3,
               color="#1f77b4", label="R2BC")
        ax.bar(x + 0.2, [r["jbc"] for r in rows], 0.4, yerr=[r["jbc_se"] for r in rows], capsize=3,
               color="#d62728", label="JBC")
        for xi, r in zip(x, rows):
            stars = "***" if r["p"] < 0.005 else "**" if r["p"] < 0.01 else "*" if r["p"] < 0.05 else ""
            top = max(r["r2bc"] + r["r2bc_se"], r["jbc"] + r["jbc_se"])
            ax.text(xi, top * 1.02 if top > 0 else 0.02, stars, ha="center")
        ax.set_xticks(x, [f"{r['interventions']} intervention" + ("" if r["interventions"] == 1 else "s") for r in rows])
        ax.set_title(task.replace("_", " "))
        ax.set_ylabel("cumulative reward (30 s)")
        ax.axhline(0, color="k", lw=0.5)
    axes[0].legend()
    fig.suptitle(f"Deployed through the sim link with sim-to-real perturbations (mean ± s.e. over {configs} initial "
                 "configurations; * one-tailed Welch p < 0.05)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--demos", type=int, default=240)
    parser.add_argument("--configs", type=int, default=20)
    parser.add_argument("--out", default="results/robot-experiment")
    parser.add_argument("--reuse", action="store_true",
                        help="summarize the deployments.json already in --out instead of deploying again")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import csv
    import time

    started = time.monotonic()
    rows, trained = [], []
    for task in TASKS:
        folders = {}
        for method in ("r2bc", "jbc"):
            run = out / "runs" / f"{task}-{method}"
            r2bc("train", "--task", task, "--method", method, "--budget", str(args.demos), "--seeds", "1",
                 "--eval-every", str(args.demos), *IMPERFECT, "--out", str(run), "--quiet")
            folders[method] = out / "exported" / f"{task}-{method}"
            r2bc("export", str(run / method), "--out", str(folders[method]))
            with open(run / "results.csv") as f:
                trained.append(list(csv.DictReader(f))[-1])
        if not args.reuse:
            rows += deploy_all(task, folders, args.configs)
    if args.reuse:
        rows = json.loads((out / "deployments.json").read_text())
        args.configs = len({r["config"] for r in rows})
    (out / "deployments.json").write_text(json.dumps(rows, indent=1))
    summary = summarize(rows)
    lines = ["| task | interventions | R2BC (mean ± s.e.) | JBC (mean ± s.e.) | R2BC − JBC | R2BC / JBC | "
             "p (one-tailed Welch) |", "|---|---|---|---|---|---|---|"]
    for r in summary:
        ratio = f"{r['ratio']:.2f}" if math.isfinite(r["ratio"]) else "– (JBC ≤ 0)"
        lines.append(f"| {r['task']} | {r['interventions']} | {r['r2bc']:.2f} ± {r['r2bc_se']:.2f} | "
                     f"{r['jbc']:.2f} ± {r['jbc_se']:.2f} | {r['r2bc'] - r['jbc']:.2f} | {ratio} | {r['p']:.4f} |")
    lines += ["", f"Mean cumulative reward over the 30 s horizon ± standard error over {args.configs} initial "
              f"configurations (the same for both methods), deployed through the sim link with sim-to-real "
              f"perturbations; p: one-tailed Welch test of R2BC > JBC. Policies trained from {args.demos} "
              "demonstrations of the simulated person (training seed 0); their scores on r2bc's 50 evaluation "
              "episodes (no perturbations, no takeovers):", "",
              "| task | method | normalized score | return | success | labelled agent-steps |", "|---|---|---|---|---|---|"]
    for t in trained:
        lines.append(f"| {t['task']} | {t['method']} | {float(t['normalized_score']):.3f} | {float(t['return']):.3f} | "
                     f"{float(t['success']):.0%} | {t['labelled_steps']} |")
    timing = out / "timing.json"
    if not args.reuse:
        timing.write_text(json.dumps({"minutes": (time.monotonic() - started) / 60}) + "\n")
    minutes = json.loads(timing.read_text())["minutes"] if timing.exists() else float("nan")
    takeovers = {(r["task"], r["method"], r["interventions"]): 0 for r in rows}
    for r in rows:
        takeovers[(r["task"], r["method"], r["interventions"])] += r["used"]
    lines += ["", "Takeovers the supervisor made (all configurations): " + ", ".join(
        f"{t} {m} budget {b}: {n}" for (t, m, b), n in takeovers.items() if b), "",
        f"Made by `python benchmarks/robot_experiment.py --demos {args.demos} --configs {args.configs}` in "
        f"{minutes:.1f} min (training skipped where the run folders were complete)."]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    figure(summary, out / "robot_experiment.png", args.configs)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
