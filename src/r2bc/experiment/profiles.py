"""The sweep's profiles beyond the paper's protocol, and how a folder's profile is compared with today's.

``r2bc sweep --profile NAME`` reads r2bc.experiment.sweep.PROFILES (quick, full); the long-horizon profile is
added to that table here, where the command line loads it, so that a profile added or changed leaves the
sweep module — whose source every sweep folder's stamp holds — as it is. A profile is configuration, not
computation: a sweep folder's stamp records its own profile's entry by value (``stale_profile``).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Optional

from r2bc.experiment.sweep import ALL_METHODS, DEFAULT_TASKS, PROFILES, Profile

__all__ = ["ALL_METHODS", "LONG_TASKS", "PROFILES", "Profile", "default_tasks", "profile_record", "stale_profile"]

#: The long-horizon profile's tasks: at 100 steps no balance or transport episode can be finished
#: (results/horizon-bound: 0% of the evaluation episodes within reach); at 300 steps 90% of balance's are, at
#: 500 steps 44% of transport's. Their experts are trained at these horizons (experts/, `r2bc expert train`).
LONG_TASKS = ("balance[horizon=300]", "transport[horizon=500]")

# The full protocol where the tasks can be finished: an episode 3 and 5 times as long holds 3 and 5 times as
# many labelled steps, so two thirds and half of the full profile's demonstrations give more data.
PROFILES["full-long"] = Profile(seeds=10, budgets={LONG_TASKS[0]: (144, 24), LONG_TASKS[1]: (144, 24)})

_TASKS = {"full-long": LONG_TASKS}


def default_tasks(name: str) -> tuple:
    """What ``r2bc sweep --profile NAME`` runs unless ``--task`` says otherwise."""
    return _TASKS.get(name, DEFAULT_TASKS)


def profile_record(name: str) -> dict:
    """A profile's entry as a folder's stamp records it (JSON: lists, not tuples)."""
    return json.loads(json.dumps(asdict(PROFILES[name])))


def stale_profile(folder: Path) -> Optional[str]:
    """Why the profile a sweep folder ran is not today's entry of that name (one line), or None: a stamp's
    sources leave the profile table out, so that only the folder's own profile counts."""
    stamp_file = Path(folder) / "stamp.json"
    recorded = json.loads(stamp_file.read_text()).get("profile") if stamp_file.exists() else None
    if not recorded:
        return None
    name = recorded["name"]
    if name not in PROFILES:
        return f"{folder} ran profile {name!r}, which is gone: rerun it under another, or archive it"
    if profile_record(name) != recorded["entry"]:
        return f"{folder} is stale: profile {name!r} changed since it ran; rerun `r2bc sweep --profile {name}`"
    return None
