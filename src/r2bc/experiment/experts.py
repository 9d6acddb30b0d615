"""The experts' table (``r2bc expert eval``): each expert beside random actions, standing still and the task's
heuristic on the 50 evaluation episodes, with what its training cost."""

from __future__ import annotations

from r2bc.collect import zero_actor
from r2bc.evaluate import evaluate, random_return
from r2bc.experts import Expert, expert_card
from r2bc.tasks import Task
from r2bc.tasks.heuristics import heuristic_actor


def expert_table(task: Task, expert: Expert, checkpoint=None, heuristic: bool = True) -> dict:
    """One row: mean return and success rate of the expert, random actions, standing still (a trivial policy:
    where it is near the expert, the normalized score cannot tell good policies from doing nothing; also
    normalized, ``still_normalized``) and, unless ``heuristic`` is False, VMAS's heuristic. ``checkpoint``: the
    expert's file, whose card says how it was trained."""
    ep = evaluate(task, expert)
    rand_ret, rand_succ = random_return(task)
    still = evaluate(task, zero_actor(task))
    expert_ret, still_ret = ep.returns.mean().item(), still.returns.mean().item()
    row = {"task": task.name, "expert": expert_ret, "expert_std": ep.returns.std().item(),
           "expert_success": ep.success.float().mean().item(), "random": rand_ret, "random_success": rand_succ,
           "still": still_ret, "still_success": still.success.float().mean().item(),
           "still_normalized": (still_ret - rand_ret) / (expert_ret - rand_ret) if expert_ret != rand_ret
           else float("nan"),
           "heuristic": None, "heuristic_success": None, "train_minutes": None}
    heuristic = heuristic_actor(task) if heuristic else None
    if heuristic is not None:
        try:
            h = evaluate(task, heuristic)
            row["heuristic"], row["heuristic_success"] = h.returns.mean().item(), h.success.float().mean().item()
        except ImportError as exc:  # navigation's heuristic needs cvxpylayers
            row["heuristic_note"] = f"needs {exc.name}"
    # a training that continued from an earlier one's best checkpoint carries that one's card: the time behind
    # the shipped checkpoint is each stage's time to its best; the time spent includes what came after
    stage, to_best, spent, frames = expert_card(task, checkpoint), 0.0, 0.0, 0
    while isinstance(stage, dict):
        to_best += stage.get("train_seconds_to_best") or 0.0
        spent += stage.get("train_seconds_total") or 0.0
        frames += stage.get("best_at_frames") or 0
        stage = stage.get("started_from")
    row.update(train_minutes=to_best / 60 or None, train_minutes_spent=spent / 60 or None, frames_to_best=frames)
    return row


def format_expert_rows(rows: list[dict]) -> str:
    """A Markdown table of ``expert_table`` rows."""
    lines = ["| task | expert return | expert success | random return | random success | standing still "
             "(return, normalized) | heuristic return | heuristic success | MAPPO frames to best "
             "| MAPPO minutes to best (spent) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["heuristic"] is None:
            h, hs = (r.get("heuristic_note", "none in VMAS"), "–")
        else:
            h, hs = f"{r['heuristic']:.3f}", f"{r['heuristic_success']:.0%}"
        minutes = f"{r['train_minutes']:.1f} ({r['train_minutes_spent']:.1f})" if r["train_minutes"] else "–"
        frames = f"{r['frames_to_best'] / 1e6:.2f}M" if r["frames_to_best"] else "–"
        lines.append(f"| {r['task']} | {r['expert']:.3f} ± {r['expert_std']:.3f} | {r['expert_success']:.0%} | "
                     f"{r['random']:.3f} | {r['random_success']:.0%} | {r['still']:.3f}, {r['still_normalized']:.2f} | "
                     f"{h} | {hs} | "
                     f"{frames} | {minutes} |")
    return "\n".join(lines)
