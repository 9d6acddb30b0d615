"""Speed of r2bc against raw VMAS and against a literal Algorithm 1 . Not run by CI.

    python benchmarks/speed.py            # the measurement in the README (takes several minutes)
    python benchmarks/speed.py --quick    # a smoke run with small settings
    python benchmarks/speed.py --collection-only   # (a) alone

(a) collection throughput against raw VMAS stepping with uniform random actions at the same batch size (the
    raw loop's reset outside its clock), in env-steps per second, medians of 5 alternating runs:
    - R2BC's own round (``r2bc_collection_vs_raw``): 10 training seeds, one round of 3 episodes each, the
      expert driving one agent per episode and labelling only it, the others on their policies — the round
      the sweep runs for R2BC and the studio runs one episode of;
    - one lockstep round of the full profile (``collection_vs_raw``): R2BC, centralized R2BC, DAgger and DART
      as the local engine batches them, with its time split (resets, acting, VMAS stepping, recording) and
      against its floor (``collection_vs_floor``): the work no loop around VMAS avoids, each term timed alone —
      VMAS stepping, each episode's reset from its own seed (what makes an episode independent of its batch),
      the expert's matmuls on the rows it labels (one agent per episode for R2BC, every agent for DAgger and
      DART), and the learned policies' on the rows they drive.
(b) one R2BC experiment (navigation, 3 agents, 96 demonstrations, the full profile's 10 training seeds (--seeds),
    evaluated on the 50 evaluation episodes at every 24 demonstrations): the batched schedule of r2bc.methods
    against r2bc.testing.literal_r2bc (one seed at a time, one episode at a time) with the same settings.
Prints ``collection_vs_raw: X`` and ``speedup_vs_literal: Y`` on lines of their own at the end.
"""

from __future__ import annotations

import argparse
import statistics
import time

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

from r2bc.testing.literal_r2bc import literal_r2bc  # the tests' reference loop


def raw_steps_per_second(task, batch: int, steps: int) -> float:
    """VMAS stepping alone (its reset before the clock: the collection's resets are a term of their own)."""
    env = make_env(task, batch)
    env.reset()
    g = torch.Generator().manual_seed(0)
    env.reset()
    start_time = time.perf_counter()
    for _ in range(steps):
        env.step([torch.rand(batch, 2, generator=g) * 2 - 1 for _ in range(task.n_agents)])
    return batch * steps / (time.perf_counter() - start_time)


def lockstep_round(task, expert, seeds: int) -> list:
    """One lockstep round of four methods' requests, each its own roles and policies, as one VMAS batch."""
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
    # every episode runs the full horizon: both loops take the same steps (no early stop of the batch)
    return requests


def alone_seconds(task, requests, episodes) -> tuple[float, float]:
    """(the expert's, the learned policies') own arithmetic in a collection: each request's calls per step on
    observations of its shapes, on the rows each acts for (the demonstrator's driven or relabelled agents), for
    the horizon, with nothing around them."""
    expert_s = policies_s = 0.0
    for (seeds, roles), got in zip(requests, episodes):
        obs = got.obs[:, :, 0]  # [S, M, N, O]: one step's observations of the request
        everyone = torch.ones(obs.shape[:-1], dtype=torch.bool)
        drives = everyone if roles.relabel or roles.drives is None else roles.drives.expand(obs.shape[:-1]) \
            if roles.drives.dim() == 3 else roles.drives[:, :, 0]
        start_time = time.perf_counter()
        for _ in range(task.horizon):
            roles.demonstrator.act(obs, drives)
        expert_s += time.perf_counter() - start_time
        if roles.others is not None:
            start_time = time.perf_counter()
            for _ in range(task.horizon):
                roles.others(obs)
            policies_s += time.perf_counter() - start_time
    return expert_s, policies_s


def r2bc_round(task, expert, seeds: int) -> list:
    """R2BC's round: each seed's N episodes, episode n demonstrating agent n (labelled alone), the others acting
    with their policies one episode at a time (as the studio steps them)."""
    N = task.n_agents
    demonstrated = (torch.arange(N)[:, None] == torch.arange(N)[None, :]).expand(seeds, N, N)
    team = Team.for_task(task, DECENTRALIZED, list(range(seeds)))
    return [(torch.arange(seeds * N).view(seeds, N), Roles(expert, drives=demonstrated, others=team.act_each))]


def rate_of(task, requests) -> tuple[float, list]:
    from r2bc.collect import collect_many

    start_time = time.perf_counter()
    episodes = collect_many(task, requests)
    seconds = time.perf_counter() - start_time
    return sum(r[0].numel() for r in requests) * task.horizon / seconds, episodes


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

    # (a) R2BC's round (10 seeds x 3 episodes), and one lockstep round of the full profile (4 methods x 10 seeds x
    # 3 episodes = 120). Raw and collection alternate, REPEATS times each, and the medians are compared: the
    # machine is noisy
    seeds_a = 2 if args.quick else 10
    demonstrator = ExpertDemonstrator(expert)
    own = r2bc_round(task, demonstrator, seeds_a)
    own_batch = seeds_a * task.n_agents
    mixed = lockstep_round(task, demonstrator, seeds_a)
    batch = 4 * seeds_a * task.n_agents
    rate_of(task, own), rate_of(task, mixed)  # warm-up: the reference to copy checks, caches
    own_raws, own_rates, raws, colls, alone, resets = [], [], [], [], [], []
    for _ in range(REPEATS):
        own_raws.append(raw_steps_per_second(task, own_batch, task.horizon))
        own_rates.append(rate_of(task, own)[0])
        raws.append(raw_steps_per_second(task, batch, task.horizon))
        ROLLOUT_SECONDS.clear()
        rate, episodes = rate_of(task, mixed)
        colls.append(rate)
        resets.append(dict(ROLLOUT_SECONDS))
        alone.append(alone_seconds(task, mixed, episodes))
    own_raw, own_rate = statistics.median(own_raws), statistics.median(own_rates)
    print(f"(a) R2BC's round, batch {own_batch}: raw VMAS {own_raw:,.0f} env-steps/s, r2bc.collect "
          f"{own_rate:,.0f} env-steps/s (medians of {REPEATS})")
    raw, coll = statistics.median(raws), statistics.median(colls)
    print(f"    the lockstep round of four methods, batch {batch}: raw VMAS {raw:,.0f} env-steps/s, r2bc.collect "
          f"{coll:,.0f} env-steps/s (medians of {REPEATS})")
    split = {k: statistics.median(r.get(k, 0.0) for r in resets) for k in resets[0]}
    total = batch * task.horizon / coll
    raw_seconds = batch * task.horizon / raw
    print(f"    one lockstep collection's {total:.2f} s: seeded per-episode resets {split.get('resets', 0):.2f}, "
          f"acting (expert and policies) {split.get('acting', 0):.2f}, VMAS stepping "
          f"{split.get('vmas stepping', 0):.2f}, recording "
          f"{split.get('stepping and recording', 0) - split.get('vmas stepping', 0):.2f}")
    expert_alone = statistics.median(a[0] for a in alone)
    policies_alone = statistics.median(a[1] for a in alone)
    floor = raw_seconds + split.get("resets", 0) + expert_alone + policies_alone
    print(f"    its floor {floor:.2f} s, each term alone: VMAS stepping {raw_seconds:.2f}, seeded resets "
          f"{split.get('resets', 0):.2f}, the expert on the rows it labels {expert_alone:.2f}, the learned "
          f"policies on the rows they drive {policies_alone:.2f}")
    print(f"r2bc_collection_vs_raw: {own_rate / own_raw:.2f}")
    print(f"collection_vs_floor: {floor / total:.2f}")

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
