"""Can any policy bring the payload to its goal within the 100-step horizon? (balance, transport, buzz wire)

    python benchmarks/horizon_bound.py [--task balance|transport|buzz_wire|all] [--out results/horizon-bound]

Bounds the expert's success rate from the physics alone. The payload is balance's package, transport's
package and buzz wire's ball. Forces between the team's bodies (agents, line, package, ball, rods) are
internal, so only the agents' own forces and gravity move the team's centre of mass (COM); walls and the floor
act from outside, but touching them ends a buzz wire episode and fails balance, and transport has none near
the package. With VMAS's integration (velocity scaled by 1 - drag once per step, then force / mass * dt over
the substeps), the COM's displacement along a direction u after T steps from rest is largest when the largest
possible force along u acts at every step: an agent's holonomic force is u_multiplier * a with a in [-1, 1]^2,
so at most u_multiplier * (|u_x| + |u_y|) along u; gravity adds M g . u. Masses, drag, u_multiplier, gravity
and substeps are read from the VMAS scenario, not typed in here.

The payload can still move relative to the COM (it rolls along balance's line; agents recoil off transport's
package). That offset is not bounded analytically here: the script measures its largest change toward the
goal in the episodes of the expert and of the heuristic (entity positions read from VMAS at every step) and
adds it to the COM bound. Printed per task: the distance the payload must travel, the COM bound, the offset
change, what the expert and the heuristic achieved, and in how many of the 50 evaluation episodes the goal
lies within the bound at all; the table of every task goes to OUT/summary.md (the README's table).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from r2bc.evaluate import evaluate
from r2bc.experts import load_expert
from r2bc.processes import set_threads
from r2bc.storage.files import write_text
from r2bc.tasks import get_task, make_env
from r2bc.tasks.heuristics import heuristic_actor

#: the payload and its goal in each VMAS scenario
PAYLOAD = {
    "balance": lambda sc: (sc.package, sc.package.goal),
    "transport": lambda sc: (sc.packages[0], sc.packages[0].goal),
    "buzz_wire": lambda sc: (sc.ball, sc.goal),
}


def com_bound(force: torch.Tensor, mass: float, drag: float, dt: float, substeps: int, steps: int) -> torch.Tensor:
    """Largest COM displacement after ``steps`` steps from rest under a constant force (any shape)."""
    v = torch.zeros_like(force)
    x = torch.zeros_like(force)
    for _ in range(steps):
        v = v * (1 - drag)
        for _ in range(substeps):
            v = v + force / mass * dt / substeps
            x = x + v * dt / substeps
    return x


HORIZONS = (100, 200, 300, 500, 800, 1200)
"""Horizons at which the second table says how many evaluation episodes a policy could finish at all."""


def bound(name: str, horizons=HORIZONS) -> tuple[str, str]:
    task = get_task(name)
    world = make_env(task, 1).world
    bodies = [e for e in world.entities if e.movable]
    masses = torch.tensor([e.mass for e in bodies])
    total = masses.sum()
    gravity = torch.as_tensor(world._gravity, dtype=torch.float32)
    drags = {e.drag for e in bodies if e.drag is not None} | {world._drag}
    if len(drags) != 1:
        raise ValueError(f"{name}: bodies have different drags {drags}; the COM recursion assumes one")
    agents = world.agents

    def probe(env):  # positions of the payload, its goal and every movable body: [B, 2 + bodies, 2]
        sc = env.scenario
        payload, goal = PAYLOAD[name](sc)
        movable = [e for e in env.world.entities if e.movable]
        return torch.stack([payload.state.pos, goal.state.pos] + [e.state.pos for e in movable], 1)

    runs = {"expert": evaluate(task, load_expert(task), probe=probe)}
    heuristic = heuristic_actor(task)
    if heuristic is not None:
        runs["heuristic"] = evaluate(task, heuristic, probe=probe)

    pos0 = runs["expert"].probe[0, :, 0]  # [E, 2 + bodies, 2] at t = 0 (identical for every actor)
    to_goal = pos0[:, 1] - pos0[:, 0]
    need = to_goal.norm(dim=-1)
    u = to_goal / need[:, None]
    force = sum(a.u_multiplier for a in agents) * u.abs().sum(-1) + total * (gravity * u).sum(-1)
    com_max = com_bound(force.clamp_min(0), float(total), next(iter(drags)), world._dt, world._substeps, task.horizon)

    offset_change, achieved = torch.zeros(()), {}
    for who, ep in runs.items():
        pos, alive = ep.probe[0], ep.alive[0]  # [E, T, 2 + bodies, 2], [E, T]
        payload = pos[:, :, 0]
        com = (pos[:, :, 2:] * masses[:, None]).sum(2) / total
        toward = ((payload - com) * u[:, None]).sum(-1)
        change = (toward - toward[:, :1]).masked_fill(~alive, float("-inf"))
        offset_change = torch.maximum(offset_change, change.max())
        last = alive.sum(1) - 1
        final = payload[torch.arange(len(last)), last]
        achieved[who] = ((final - payload[:, 0]) * u).sum(-1)

    reachable = need <= com_max + offset_change
    print(f"== {name}: {len(agents)} agents, u_multiplier {agents[0].u_multiplier}, movable masses "
          f"{'+'.join(f'{m:g}' for m in masses.tolist())} = {total:g}, gravity {tuple(gravity.tolist())}, "
          f"drag {world._drag}, {world._substeps} substeps, {task.horizon} steps")
    print(f"  distance the payload must travel: mean {need.mean():.3f} (min {need.min():.3f}, max {need.max():.3f})")
    print(f"  the team's COM can travel at most: mean {com_max.mean():.3f} (max {com_max.max():.3f}) toward it")
    print(f"  largest measured change of the payload's offset from the COM toward the goal: {offset_change:.3f}")
    for who, gain in achieved.items():
        print(f"  {who} moved the payload {gain.mean():.3f} toward the goal (max {gain.max():.3f}); "
              f"return {runs[who].returns.mean():.3f}, success {runs[who].success.float().mean():.0%}")
    print(f"  evaluation episodes whose goal lies within the bound: {reachable.float().mean():.0%}")
    # the same bound at longer horizons (the offset change as measured in 100 steps): where a long-horizon
    # profile must end for some episode to be within reach
    within = []
    for h in horizons:
        reach = com_bound(force.clamp_min(0), float(total), next(iter(drags)), world._dt, world._substeps, h)
        within.append(f"{(need <= reach + offset_change).float().mean():.0%}")
    return (f"| {name} | {need.mean():.2f}, {need.min():.2f} | {com_max.mean():.2f}, {com_max.max():.2f} | "
            f"{offset_change:.2f} | {achieved['expert'].mean():.2f} | {reachable.float().mean():.0%} |",
            f"| {name} | " + " | ".join(within) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="all", choices=[*PAYLOAD, "all"])
    parser.add_argument("--out", default="results/horizon-bound", help="folder of the summary table")
    args = parser.parse_args()
    set_threads()
    rows = [bound(name) for name in (PAYLOAD if args.task == "all" else [args.task])]
    table = ["| task | package must travel (mean, min) | centre of mass can travel (mean, max) | + offset change "
             "| expert moved it | episodes within reach |", "|---|---|---|---|---|---|", *(r[0] for r in rows), "",
             "Evaluation episodes whose goal lies within the bound at longer horizons (steps; the offset change as "
             "measured in 100):", "", "| task | " + " | ".join(str(h) for h in HORIZONS) + " |",
             "|---|" + "---|" * len(HORIZONS), *(r[1] for r in rows)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "summary.md", "\n".join(table) + f"\n\nWritten by `python benchmarks/horizon_bound.py "
               f"--task {args.task}`: distances in VMAS units toward each evaluation episode's goal, over the 50 "
               f"evaluation episodes, each task at its horizon (100 steps).\n")
    from r2bc.storage.stamps import script_command, write_stamp

    write_stamp(out, script_command())  # the code these numbers came from
    print(f"wrote {out / 'summary.md'}")


if __name__ == "__main__":
    main()
