"""Where the time goes: wall-clock seconds accumulated per phase (collection, fitting, evaluation)."""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

SECONDS: dict[str, float] = defaultdict(float)
#: Inside every batched rollout (r2bc.collect.collect_many), for the profile (benchmarks/profile_sweep.py): seconds
#: resetting, acting (policies and demonstrators), stepping VMAS and recording, and the (episodes in the batch,
#: steps taken) of each rollout, whose raw VMAS stepping is the lower bound.
ROLLOUT_SECONDS: dict[str, float] = defaultdict(float)
ROLLOUT_BATCHES: list[tuple[int, int]] = []


@contextmanager
def timed(phase: str):
    start = time.perf_counter()
    try:
        yield
    finally:
        SECONDS[phase] += time.perf_counter() - start


def phases(start: float) -> dict:
    """Wall seconds since ``start`` (a ``time.perf_counter()``) and the collection / fitting / evaluation split
    (a lockstep batch holding both demonstrations and evaluations counts as collection)."""
    return {"wall_seconds": round(time.perf_counter() - start, 1),
            **{k: round(SECONDS.get(k, 0.0), 1) for k in ("collection", "fitting", "evaluation")}}
