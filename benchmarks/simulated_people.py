"""The paper's human experiment (section VI), with a simulated person: round-robin vs joint demonstrations.

    python benchmarks/simulated_people.py [--out results/simulated-person] [--seeds 5]

The simulated person is the shipped navigation expert seen through human-like imperfections: a 0.25 s reaction
delay and stick noise of 0.1 (in stick units), and when it drives all three robots at once it attends to two
sticks at a time, shifting every 2 s (the paper's demonstrator "often focused on only 1-2 agents at once").

(a) Through the studio, as a person would teach (the commands below, the page's own websocket messages):
    a 48-demonstration round-robin session taught by R2BC, scored with ``r2bc eval``; a 48-demonstration joint
    session, trained on by JBC and decentralized JBC with ``r2bc train --demos`` (3 training seeds).
(b) The same simulated person in the batched rollout, at batch speed: R2BC, JBC and decentralized JBC over
    ``--seeds`` training seeds (``r2bc train``), for intervals around the single sessions of (a).
Writes the commands' outputs and a summary table (``summary.md``) to ``--out``.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd

IMPERFECTIONS = ["--reaction-delay", "0.25", "--stick-noise", "0.1"]
ATTENTION = ["--attention", "2", "--attention-period", "2"]


def r2bc(*args: str) -> str:
    cmd = [sys.executable, "-m", "r2bc.cli", *args]
    print("$ r2bc " + " ".join(args), flush=True)
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(done.stdout + done.stderr)
    return done.stdout


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="results/simulated-person")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--budget", type=int, default=48)
    args = parser.parse_args()
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    b = str(args.budget)
    log = []
    log.append(r2bc("teach", "--session", str(out / "sessions/round-robin"), "--demonstrator", "expert",
                    *IMPERFECTIONS, "--speed", "max", "--budget", b, "--port", "0"))
    log.append(r2bc("teach", "--session", str(out / "sessions/joint"), "--mode", "joint", "--demonstrator", "expert",
                    *IMPERFECTIONS, *ATTENTION, "--speed", "max", "--budget", b, "--port", "0"))
    rr_eval = r2bc("eval", str(out / "sessions/round-robin"))
    log.append(rr_eval)
    log.append(r2bc("train", "--demos", str(out / "sessions/joint"), "--method", "jbc", "dec_jbc", "--seeds", "3",
                    "--eval-every", b, "--out", str(out / "runs/joint-session"), "--quiet"))
    log.append(r2bc("train", "--task", "navigation", "--method", "r2bc", "jbc", "dec_jbc", "--budget", b,
                    "--seeds", str(args.seeds), "--eval-every", str(args.budget // 2), *IMPERFECTIONS, *ATTENTION,
                    "--out", str(out / "runs/batched"), "--quiet"))
    (out / "log.txt").write_text("\n".join(log))
    # the sessions and run folders stay beside (not committed); their tables are copied up
    shutil.copy(out / "runs/joint-session/results.csv", out / "joint-session-results.csv")
    shutil.copy(out / "runs/batched/results.csv", out / "batched-results.csv")

    score_rr = float(rr_eval.split("normalized score ")[1].split()[0])
    joint = pd.read_csv(out / "runs/joint-session/results.csv")
    batched = pd.read_csv(out / "runs/batched/results.csv")
    final = lambda df, m: df[(df.method == m) & (df.eval_point == df.eval_point.max())].normalized_score
    rows = [("R2BC", "round-robin session (studio)", f"{score_rr:.3f}", "1 session"),
            ("JBC", "joint session (studio)", f"{final(joint, 'jbc').mean():.3f} ± {final(joint, 'jbc').std():.3f}",
             "3 training seeds on the session"),
            ("Dec-JBC", "joint session (studio)",
             f"{final(joint, 'dec_jbc').mean():.3f} ± {final(joint, 'dec_jbc').std():.3f}", "3 training seeds on the session")]
    for m, name in [("r2bc", "R2BC"), ("jbc", "JBC"), ("dec_jbc", "Dec-JBC")]:
        s = final(batched, m)
        rows.append((name, "batched rollout", f"{s.mean():.3f} ± {s.std():.3f}", f"{len(s)} training seeds"))
    table = ["| method | demonstrations from | normalized score at " + b + " (mean ± sd) | over |", "|---|---|---|---|"]
    table += [f"| {a} | {b_} | {c} | {d} |" for a, b_, c, d in rows]
    (out / "summary.md").write_text("\n".join(table) + "\n")
    print("\n".join(table))


if __name__ == "__main__":
    main()
