"""Where the time goes: wall-clock seconds accumulated per phase (collection, fitting, evaluation)."""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

SECONDS: dict[str, float] = defaultdict(float)


@contextmanager
def timed(phase: str):
    start = time.perf_counter()
    try:
        yield
    finally:
        SECONDS[phase] += time.perf_counter() - start
