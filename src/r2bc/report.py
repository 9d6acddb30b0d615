"""Tables that people read: the experts beside random and VMAS's heuristic on the 50 evaluation episodes."""

from __future__ import annotations

from r2bc.evaluate import evaluate, random_return
from r2bc.experts import Expert, expert_card
from r2bc.experts.heuristic import heuristic_actor
from r2bc.tasks import Task


def expert_table(task: Task, expert: Expert) -> dict:
    """One row: mean return and success rate of the expert, random actions and the heuristic."""
    ep = evaluate(task, expert)
    rand_ret, rand_succ = random_return(task)
    row = {"task": task.name, "expert": ep.returns.mean().item(), "expert_std": ep.returns.std().item(),
           "expert_success": ep.success.float().mean().item(), "random": rand_ret, "random_success": rand_succ,
           "heuristic": None, "heuristic_success": None, "train_minutes": None}
    heuristic = heuristic_actor(task)
    if heuristic is not None:
        try:
            h = evaluate(task, heuristic)
            row["heuristic"], row["heuristic_success"] = h.returns.mean().item(), h.success.float().mean().item()
        except ImportError as exc:  # navigation's heuristic needs cvxpylayers
            row["heuristic_note"] = f"needs {exc.name}"
    card = expert_card(task)
    if card.get("train_seconds_to_best"):
        row["train_minutes"] = card["train_seconds_to_best"] / 60
    return row


def format_expert_rows(rows: list[dict]) -> str:
    """A Markdown table of ``expert_table`` rows."""
    lines = ["| task | expert return | expert success | random return | random success | heuristic return "
             "| heuristic success | MAPPO minutes to best |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["heuristic"] is None:
            h, hs = (r.get("heuristic_note", "none in VMAS"), "–")
        else:
            h, hs = f"{r['heuristic']:.3f}", f"{r['heuristic_success']:.0%}"
        minutes = f"{r['train_minutes']:.1f}" if r["train_minutes"] else "–"
        lines.append(f"| {r['task']} | {r['expert']:.3f} ± {r['expert_std']:.3f} | {r['expert_success']:.0%} | "
                     f"{r['random']:.3f} | {r['random_success']:.0%} | {h} | {hs} | {minutes} |")
    return "\n".join(lines)
