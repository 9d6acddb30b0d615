"""What the live loop was doing when a tick came late: a sampler of the loop thread's stack, for diagnosis.

``R2BC_STALL_TRACE=FILE r2bc teach ...`` samples the loop thread's Python stack every 2 ms on a thread of its
own; whenever a tick starts more than 20 ms after its deadline, the samples between the deadline and the tick go
to FILE as one JSON line (the tick, how late, and each sample's time and innermost frames). A sample the sampler
could not take on time (it needs the interpreter lock, as the loop does) shows as a gap between two samples.
"""

from __future__ import annotations

import collections
import json
import os
import sys
import threading
import time
import traceback
from typing import Optional

LATE = 0.020
PERIOD = 0.002


class StallTrace:
    """Samples the calling thread's stack while ``path`` is set; without a path, does nothing."""

    def __init__(self, path: Optional[str] = None):
        self.path, self.loop = path, threading.get_ident()
        self.samples: collections.deque = collections.deque(maxlen=2000)
        self._stop = threading.Event()
        if path:
            threading.Thread(target=self._sample, daemon=True, name="r2bc-stall-trace").start()

    @classmethod
    def from_environment(cls) -> "StallTrace":
        return cls(os.environ.get("R2BC_STALL_TRACE"))

    def _sample(self) -> None:
        while not self._stop.wait(PERIOD):
            frame = sys._current_frames().get(self.loop)
            if frame is not None:
                stack = [f"{f.filename.rsplit('/', 2)[-2:]!s}:{f.lineno} {f.name}"
                         for f in traceback.extract_stack(frame)[-6:]]
                self.samples.append((time.monotonic(), stack))

    def tick(self, tick: int, deadline: float, now: float) -> None:
        """Record the samples of a late tick's wait (``deadline`` and ``now`` on time.monotonic)."""
        if not self.path or now - deadline <= LATE:
            return
        window = [(round(1000 * (t - deadline), 1), s) for t, s in list(self.samples) if deadline - 0.05 <= t <= now]
        with open(self.path, "a") as f:
            f.write(json.dumps({"tick": tick, "late_ms": round(1000 * (now - deadline), 1), "samples": window}) + "\n")

    def close(self) -> None:
        self._stop.set()
