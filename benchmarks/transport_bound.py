"""How far can 3 agents move transport's 50-kg package in the 100-step horizon? (bounds the expert's success)

    python benchmarks/transport_bound.py

Runs the shipped expert and VMAS's heuristic on the 50 evaluation episodes and prints the package's initial
distance to its goal (the return if the package reached it: reward is 100 x the distance gained) against the
best per-step gain either achieved, times the steps left after the agents first reach the package.
"""

import torch

from r2bc.cli import set_threads
from r2bc.evaluate import evaluate
from r2bc.experts import load_expert
from r2bc.experts.heuristic import heuristic_actor
from r2bc.tasks import get_task

set_threads()
task = get_task("transport")
for name, actor in [("expert", load_expert(task)), ("heuristic", heuristic_actor(task))]:
    ep = evaluate(task, actor)
    dist0 = ep.obs[0, :, 0, 0, 4:6].norm(dim=-1)  # package - goal, seen by agent 0 at t = 0
    best_rate = ep.reward[0].max(1).values  # 100 x the best distance gained in one step
    first_push = (ep.reward[0] > 1e-3).float().argmax(1)
    reachable = best_rate * (task.horizon - first_push)
    print(f"{name}: return {ep.returns.mean():.2f}; needed to reach the goal {100 * dist0.mean():.1f} "
          f"(median {100 * dist0.median():.1f}); best per-step gain {best_rate.mean():.3f}, so at most "
          f"{reachable.mean():.1f} reachable in the steps after the first push; "
          f"episodes where that reaches the goal: {(reachable >= 100 * dist0).float().mean():.0%}")
