"""Speed of r2bc against raw VMAS and against a literal Algorithm 1 . Not run by CI.

    python benchmarks/speed.py            # the measurement in the README (takes several minutes)
    python benchmarks/speed.py --quick    # a smoke run with small settings
    python benchmarks/speed.py --collection-only   # (a) alone

(a) collection throughput: one lockstep round of the full profile on navigation (r2bc.collect.collect_many:
    R2BC, centralized R2BC, DAgger and DART, 10 training seeds, one round of 3 episodes each, as the local
    engine batches them: the expert and the learned policies acting per request, labels and masks recorded)
    against raw VMAS stepping with uniform random actions at the same batch size, in env-steps per second;
    the collection includes r2bc's seeded per-episode resets, the raw loop one plain batched reset. Medians of
    5 alternating runs; the collection's time split (resets, acting, VMAS stepping, recording), and the floor
    no loop around VMAS can go below: raw stepping, the seeded resets and the expert's matmuls timed alone.
(b) one R2BC experiment (navigation, 3 agents, 96 demonstrations, the full profile's 10 training seeds (--seeds),
    evaluated on the 50 evaluation episodes at every 24 demonstrations): the batched schedule of r2bc.methods
    against tests/literal_r2bc.py (one seed at a time, one episode at a time) with the same settings.
Prints ``collection_vs_raw: X`` and ``speedup_vs_literal: Y`` on lines of their own at the end.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

from r2bc.collect import Roles
from r2bc.demonstrators import ExpertDemonstrator
from r2bc.evaluate import evaluate, reference
from r2bc.experts import load_expert
from r2bc.methods import Context, get_method
from r2bc.policies import DECENTRALIZED, Team
from r2bc.processes import set_threads
from r2bc.tasks import get_task, make_env
from r2bc.timing import ROLLOUT_SECONDS

REPEATS = 5

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from literal_r2bc import literal_r2bc  # noqa: E402  (the tests' reference loop)


def raw_steps_per_second(task, batch: int, steps: int) -> float:
    env = make_env(task, batch)
    env.reset()
    g = torch.Generator().manual_seed(0)
    start_time = time.perf_counter()
    env.reset()
    for _ in range(steps):
        env.step([torch.rand(batch, 2, generator=g) * 2 - 1 for _ in range(task.n_agents)])
    return batch * steps / (time.perf_counter() - start_time)


def collect_steps_per_second(task, expert, seeds: int) -> float:
    """One lockstep round of four methods' requests, each its own roles and policies, as one VMAS batch."""
    from r2bc.collect import collect_many
    from r2bc.policies import JOINT

    N = task.n_agents
    train_seeds = torch.arange(seeds * N).view(seeds, N)
    demonstrated = (torch.arange(N)[:, None] == torch.arange(N)[None, :]).expand(seeds, N, N)
    decentralized, joint = (Team.for_task(task, kind, list(range(seeds))) for kind in (DECENTRALIZED, JOINT))
    requests = [(train_seeds, Roles(expert, drives=demonstrated, others=decentralized.act_each)),  # R2BC
                (train_seeds + 1000, Roles(expert, drives=demonstrated, others=joint.act_each)),  # centralized R2BC
                (train_seeds + 2000, Roles(expert, drives=torch.rand(seeds, N, task.horizon, N) < 0.5,
                                           others=joint.act, relabel=True)),  # DAgger
                (train_seeds + 3000, Roles(expert, perturb=0.1 * torch.randn(seeds, N, task.horizon, N, 2),
                                           relabel=True))]  # DART
    start_time = time.perf_counter()
    episodes = collect_many(task, requests)
    seconds = time.perf_counter() - start_time
    # every episode runs the full horizon: both loops take the same steps (no early stop of the batch)
    return sum(r[0].numel() for r in requests) * task.horizon / seconds, episodes


def demonstrator_seconds(task, demonstrator, episodes) -> float:
    """The demonstrator's own arithmetic in (a): its four calls per step (one per method's request) on
    observations of the requests' shapes, for the horizon, with nothing around them."""
    obs = episodes[0].obs[:, :, 0]  # [S, M, N, O]: one step's observations of a request
    drives = torch.ones(obs.shape[:-1], dtype=torch.bool)
    start_time = time.perf_counter()
    for _ in range(task.horizon):
        for _ in episodes:
            demonstrator.act(obs, drives)
    return time.perf_counter() - start_time


def batched_r2bc(task, expert, seeds, budget, eval_every):
    ctx = Context(task, expert, list(range(seeds)), budget=budget)
    method = get_method("r2bc")
    team, state = ctx.new_team(method.team_kind), ctx.start()
    returns = {}
    for target in range(eval_every, budget + 1, eval_every):
        while state.demos < target:
            state = method.advance(ctx, state, team, target)
        returns[target] = evaluate(task, team.act, groups=seeds).returns.mean(1)
    return returns


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seeds", type=int, default=10, help="(b)'s training seeds (the full profile's 10)")
    parser.add_argument("--collection-only", action="store_true", help="(a) alone (a minute; (b) takes 10 or more)")
    args = parser.parse_args()
    set_threads()
    task = get_task("navigation")
    expert = load_expert(task)
    budget, seeds, eval_every = (12, 2, 6) if args.quick else (96, args.seeds, 24)

    # (a) one lockstep round of the full profile: 4 methods x 10 seeds x 3 episodes = 120 episodes. Raw and
    # collection alternate, REPEATS times each, and the medians are compared: the machine is noisy
    seeds_a = 2 if args.quick else 10
    batch = 4 * seeds_a * task.n_agents
    demonstrator = ExpertDemonstrator(expert)
    collect_steps_per_second(task, demonstrator, seeds_a)  # warm-up: the reference to copy checks, caches
    raws, colls, expert_s = [], [], []
    ROLLOUT_SECONDS.clear()
    for _ in range(REPEATS):
        raws.append(raw_steps_per_second(task, batch, task.horizon))
        rate, episodes = collect_steps_per_second(task, demonstrator, seeds_a)
        colls.append(rate)
        expert_s.append(demonstrator_seconds(task, demonstrator, episodes))
    raw, coll = statistics.median(raws), statistics.median(colls)
    print(f"(a) batch {batch}: raw VMAS {raw:,.0f} env-steps/s, r2bc.collect {coll:,.0f} env-steps/s "
          f"(medians of {REPEATS})")
    split = {k: v / REPEATS for k, v in ROLLOUT_SECONDS.items()}
    total = sum(v for k, v in split.items() if k != "vmas stepping") or 1.0
    raw_seconds = batch * task.horizon / raw
    print(f"    one collection's {total:.2f} s: seeded per-episode resets {split.get('resets', 0):.2f}, acting "
          f"(expert and policies) {split.get('acting', 0):.2f}, VMAS stepping {split.get('vmas stepping', 0):.2f}, "
          f"recording {split.get('stepping and recording', 0) - split.get('vmas stepping', 0):.2f}; "
          f"raw VMAS stepping {raw_seconds:.2f}")
    # what no loop around VMAS can avoid: stepping, each episode's reset from its own seed, the expert's matmuls
    floor = raw_seconds + split.get("resets", 0) + statistics.median(expert_s)
    print(f"    of the acting, the expert's own matmuls alone {statistics.median(expert_s):.2f} s: raw VMAS, the "
          f"seeded resets and those make {floor:.2f} s, so such a collection can reach at most "
          f"{raw_seconds / floor:.2f} of raw VMAS")

    if args.collection_only:
        print(f"collection_vs_raw: {coll / raw:.2f}")
        return
    # (b) the experiment, batched then literal
    t0 = time.perf_counter()
    batched = batched_r2bc(task, demonstrator, seeds, budget, eval_every)
    batched_s = time.perf_counter() - t0
    print(f"(b) batched R2BC, {seeds} seeds: {batched_s:.1f} s")
    t0 = time.perf_counter()
    literal = [literal_r2bc(task, demonstrator, s, budget, eval_points=range(eval_every, budget + 1, eval_every))
               for s in range(seeds)]
    literal_s = time.perf_counter() - t0
    print(f"(b) literal R2BC, {seeds} seeds one after another: {literal_s:.1f} s")
    ref = reference(task, expert)
    for d in batched:
        lit = torch.tensor([sum(r["returns"][d]) / len(r["returns"][d]) for r in literal])
        print(f"    demos {d}: normalized score batched {ref.normalize(batched[d]).mean():.3f}, "
              f"literal {ref.normalize(lit).mean():.3f}")
    print(f"collection_vs_raw: {coll / raw:.2f}")
    print(f"speedup_vs_literal: {literal_s / batched_s:.1f}")


if __name__ == "__main__":
    main()
