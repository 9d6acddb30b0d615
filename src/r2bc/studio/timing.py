"""How a live session keeps time: its options (real time, slow motion or lockstep; the countdown; the deadman),
the clock of the deadline schedule, and the record of how an episode's ticks kept time."""

from __future__ import annotations

import asyncio
import gc
import os
import time
from dataclasses import dataclass
from typing import Optional

from r2bc.web.pages import COUNTDOWN, DEADMAN


@dataclass(frozen=True)
class StudioOptions:
    countdown: float = COUNTDOWN
    """Seconds of 3-2-1 before each episode (and after a pause)."""
    speed: float = 1.0
    """Simulated seconds per wall second: 1 real time, 0.5 slow motion for beginners. 0: lockstep, each tick
    waits for the demonstrator's answer to the previous state (a simulated person at full speed)."""
    deadman: float = DEADMAN
    """Input older than this (seconds) gives zero action and pauses the episode."""
    lockstep_timeout: float = 10.0
    wait_for_refit: bool = True
    """Algorithm 1: the next episode waits for the refit. False: episodes continue on the current policies
    and refits are swapped in when they arrive (an explicit option, never the default)."""
    stop_after: Optional[int] = None
    """Stop (and close the studio) once the session holds this many demonstrations and their refit and score
    are in."""
    views: tuple = ("teach", "watch", "replay")
    """The views the page offers (a study's condition: teach only, so its person-minutes are all teaching)."""
    joint_gamepads: bool = False
    """Joint demonstrations start only with the gamepads the stick mapping needs connected (a study's plan:
    one person at the keyboard cannot drive every robot at once)."""


class Clock:
    """Wall time for the deadline schedule; tests replace it with a fake one."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, t: float) -> None:
        await asyncio.sleep(max(0.0, t - self.now()))


LATE_TICK_MS = 250.0
"""A tick this late (ms) against its deadline is a stutter a person sees: a study shows it to the experimenter
and marks the condition in its report."""


def tick_timing(late: list[float], step_seconds: list[float]) -> dict:
    """How the episode's ticks kept time: lateness against the deadline schedule (real time only) and the
    time one tick's step took (policies, physics, recording)."""
    def ms(values, q):
        if not values:
            return None
        ordered = sorted(values)
        return round(1000 * ordered[min(len(ordered) - 1, int(q * len(ordered)))], 3)

    worst = sorted(range(len(late)), key=lambda t: -late[t])[:3]
    return {"tick_late_max_ms": ms(late, 1.0), "tick_late_p99_ms": ms(late, 0.99),
            "tick_late_worst": [[t, round(1000 * late[t], 3)] for t in worst],  # [tick, ms]: where to look
            "niceness": os.getpriority(os.PRIO_PROCESS, 0),
            "step_ms_median": ms(step_seconds, 0.5), "step_ms_max": ms(step_seconds, 1.0), "ticks": len(step_seconds)}


def freeze_collector() -> None:
    """Move start-up's objects (torch, VMAS, the web server: about 185,000) out of the cyclic collector's sight:
    a full collection over them took 135 ms on a quiet machine — more than a tick's period — whenever Python
    chose to run one, which made the rare very late tick."""
    gc.collect()
    gc.freeze()


def hold_collections(hold: bool) -> None:
    """Hold the cyclic collector during an episode and run it when the episode ends, at the card, where nothing
    waits on a deadline (an episode's few hundred ticks make little cyclic garbage; reference counting frees
    the rest as it goes)."""
    if hold:
        gc.disable()
    else:
        gc.enable()
        gc.collect()


def link_latency(delays: list[int], rtts: list[float]) -> dict:
    """An episode's latency for its manifest line: ticks between what the person saw and when it acted, and the
    link's round trip as the page measured it."""
    out = {"delay_ticks_mean": round(sum(delays) / len(delays), 2) if delays else 0.0,
           "delay_ticks_max": max(delays, default=0)}
    if rtts:
        ordered = sorted(rtts)
        out.update(rtt_ms_median=round(ordered[len(ordered) // 2], 1), rtt_ms_max=round(ordered[-1], 1))
    return out
