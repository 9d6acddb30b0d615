"""The machine's processes from /proc: what a test started, and what outlived its parent."""

from __future__ import annotations

import os
import time
from pathlib import Path


def processes() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, command line) of every process now (Linux)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat[stat.rindex(")") + 2 :].split()[1])
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except (OSError, ValueError):
            continue  # it ended while we looked
        out[int(entry.name)] = (ppid, cmdline)
    return out


def descendants(pid: int, table: dict | None = None) -> set[int]:
    """Every process below ``pid`` (children, their children, ...)."""
    table = table if table is not None else processes()
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, (ppid, _) in table.items() if ppid in frontier} - found
        found |= frontier
    return found


def alive(pids) -> set[int]:
    table = processes()
    return {p for p in pids if p in table}


def wait_gone(pids, seconds: float) -> set[int]:
    """The processes of ``pids`` still alive after waiting up to ``seconds`` for them to end."""
    deadline = time.monotonic() + seconds
    left = alive(pids)
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = alive(left)
    return left


def orphans(before: set[int]) -> dict[int, str]:
    """r2bc's processes (workers of a studio, Ray's, a browser's) that now run without their parent, and did
    not before."""
    table = processes()
    me = os.getpid()
    return {p: cmd for p, (ppid, cmd) in table.items() if p not in before and p != me and ppid == 1
            and any(mark in cmd for mark in ("spawn_main", "r2bc", "ray", "chromium", "resource_tracker"))}
