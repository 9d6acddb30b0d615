"""How far a training seed drifts when other seeds share its batch (tests check the first two rounds exactly).

    python benchmarks/seed_independence.py [--rounds 8]

For every method: seed 1 alone against seed 1 beside seeds 0 and 2, on navigation with the shipped expert.
Prints, per round, the largest difference of the kept observations and labels. Each seed draws from its own
random streams, so what is left is float rounding: policies fit in an ensemble of another size and physics run
in a batch of another size differ in the last bits, which contact dynamics amplify over later rounds.
"""

from __future__ import annotations

import argparse

from r2bc.demonstrators import ExpertDemonstrator
from r2bc.experts import load_expert
from r2bc.methods import METHODS, Context, get_method
from r2bc.processes import set_threads
from r2bc.tasks import get_task


def run(ctx, name, budget):
    method = get_method(name)
    team, state = ctx.new_team(method.team_kind), ctx.start()
    while state.demos < budget:
        state = method.advance(ctx, state, team, budget if not method.round_robin else state.demos + ctx.task.n_agents)
    return state.buffer


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=8)
    args = parser.parse_args()
    set_threads()
    task = get_task("navigation")
    demonstrator = ExpertDemonstrator(load_expert(task))
    N, budget = task.n_agents, args.rounds * task.n_agents
    for name in METHODS:
        alone = run(Context(task, demonstrator, [1], budget=budget), name, budget)
        crowd = run(Context(task, demonstrator, [0, 1, 2], budget=budget), name, budget)
        drift = []
        for r in range(args.rounds):
            e = slice(r * N, (r + 1) * N)
            same_steps = bool((alone.keep[0, e] == crowd.keep[1, e]).all())
            both = alone.keep[0, e] & crowd.keep[1, e]
            d = max((alone.obs[0, e] - crowd.obs[1, e]).abs()[both].max().item(),
                    (alone.label[0, e] - crowd.label[1, e]).abs()[both].max().item()) if both.any() else 0.0
            drift.append(f"{d:.0e}" + ("" if same_steps else "*"))
        print(f"{name:15s} max difference per round: {' '.join(drift)}")
    print("(* the two buffers hold different steps in that round: an episode ended at another step)")


if __name__ == "__main__":
    main()
