"""Why MAPPO experts of scenarios nobody tuned lose to random, and the setting that fixes it.

    python benchmarks/weak_experts.py [--scenarios flocking passage] [--frames 240000] [--work expert_runs/weak]
                                      [--out results/weak-experts]

For each VMAS scenario, two MAPPO trainings from the command line, as a user would run them:
``r2bc expert train --task vmas:<scenario> --frames F`` (BenchMARL's Gaussian scale, about 1 before tanh, at the
start) and the same with ``--start-std 0.2``. Each checkpoint r2bc keeps (the best mean action on the validation
episodes) is then looked at on the validation episodes: its mean action (what r2bc uses: the expert), the
stochastic policy MAPPO trained and collected with (``Expert.sampled``), the mean action scaled by 0.25, and the
Gaussian's scale; and on the 50 evaluation episodes beside random, standing still and VMAS's heuristic (its card).
A training whose checkpoint exists in ``--work`` is not run again. Writes ``OUT/summary.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

VARIANTS = {"BenchMARL's default scale": [], "--start-std 0.2": ["--start-std", "0.2"]}


def train(scenario: str, variant: str, frames: int, work: Path) -> Path:
    name = f"{scenario}-{'default' if not VARIANTS[variant] else 'start-std-0.2'}"
    checkpoint = work / f"{name}.pt"
    if not checkpoint.exists():
        command = [sys.executable, "-m", "r2bc.cli", "expert", "train", "--task", f"vmas:{scenario}", "--frames",
                   str(frames), *VARIANTS[variant], "--out", str(checkpoint), "--work-dir", str(work / name)]
        print("$ r2bc " + " ".join(command[3:]), flush=True)
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return checkpoint


def look_at(scenario: str, checkpoint: Path) -> dict:
    import torch

    from r2bc.evaluate import evaluate
    from r2bc.experts import load_expert
    from r2bc.tasks import VALIDATION_NAMESPACE, get_task

    task = get_task(f"vmas:{scenario}")
    expert = load_expert(task, checkpoint)
    score = lambda actor: evaluate(task, actor, namespace=VALIDATION_NAMESPACE).returns.mean().item()
    with torch.no_grad():
        episodes = evaluate(task, expert, namespace=VALIDATION_NAMESPACE)
        pre = expert.net(episodes.obs.flatten(0, -2))[..., task.action_dim:]
        scale = torch.nn.functional.softplus(pre + torch.log(torch.expm1(torch.tensor(1.0)))).mean().item()
    card = json.loads(checkpoint.with_suffix(".json").read_text())
    return {"mean_action": score(expert), "sampled": score(expert.sampled(torch.Generator().manual_seed(0))),
            "quarter": score(lambda obs: 0.25 * expert(obs)), "scale": scale, "card": card}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["flocking", "passage"])
    parser.add_argument("--frames", type=int, default=240_000)
    parser.add_argument("--work", default="expert_runs/weak")
    parser.add_argument("--out", default="results/weak-experts")
    args = parser.parse_args()
    work, out = Path(args.work), Path(args.out)
    work.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    lines = ["| scenario | training | expert on the 50 evaluation episodes | random | standing still | VMAS's "
             "heuristic | verdict | validation: mean action (the expert) | validation: MAPPO's own noisy policy | "
             "validation: mean action x 0.25 | Gaussian scale (pre-tanh) | best at frames |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for scenario in args.scenarios:
        for variant in VARIANTS:
            r = look_at(scenario, train(scenario, variant, args.frames, work))
            c = r["card"]
            heuristic = f"{c['heuristic_return']:.3f}" if c.get("heuristic_return") is not None else "none"
            lines.append(f"| {scenario} | {variant} | {c['eval_return']:.3f} | {c['random_return']:.3f} | "
                         f"{c['still_return']:.3f} | {heuristic} | {'weak: refused' if c.get('weak') else 'beats both'}"
                         f" | {r['mean_action']:.3f} | {r['sampled']:.3f} | {r['quarter']:.3f} | {r['scale']:.2f} | "
                         f"{c.get('best_at_frames')} |")
    lines += ["", f"Made by `python benchmarks/weak_experts.py --scenarios {' '.join(args.scenarios)} --frames "
              f"{args.frames}`: MAPPO for {args.frames} frames from scratch, the checkpoint r2bc keeps (the best mean "
              "action on the validation episodes); returns are the team's, summed over the 100-step episode."]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
