"""The sweep's profiles: which tasks, seeds and demonstration budgets ``r2bc sweep --profile NAME`` runs.

A profile is configuration, not computation: a sweep folder's stamp records its profile's entry by value
(r2bc.storage.stamps), so adding or changing another profile leaves folders made under this one fresh.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

from r2bc.methods import METHODS
from r2bc.tasks import PAPER_TASKS

ALL_METHODS = tuple(METHODS)


@dataclass(frozen=True)
class Profile:
    seeds: int
    budgets: dict
    """task -> (budget, eval_every) in demonstration episodes."""
    methods: tuple = ALL_METHODS
    tasks: tuple = PAPER_TASKS
    """What the sweep runs unless ``--task`` says otherwise."""


#: The long-horizon profile's tasks: at 100 steps no balance or transport episode can be finished
#: (results/horizon-bound: 0% of the evaluation episodes within reach); at 300 steps 90% of balance's are, at
#: 500 steps 44% of transport's. Their experts are trained at these horizons (experts/, `r2bc expert train`).
LONG_TASKS = ("balance[horizon=300]", "transport[horizon=500]")

PROFILES = {
    "quick": Profile(seeds=2, budgets={"navigation": (12, 6), "balance": (12, 6), "buzz_wire": (8, 4),
                                       "transport": (12, 6), "robot_navigation": (6, 3), "block_pushing": (6, 3)}),
    # Past the paper's crossing points (R2BC overtakes JBC after 96, 144 and 54 demonstrations on navigation,
    # balance and buzz wire) so that each curve can level off; transport's curves were still rising at 144.
    "full": Profile(seeds=10, budgets={"navigation": (144, 24), "balance": (216, 36), "buzz_wire": (96, 16),
                                      "transport": (288, 48), "robot_navigation": (240, 48),
                                      "block_pushing": (240, 48)}),
    # The same protocol where the tasks can be finished: an episode 3 and 5 times as long holds 3 and 5 times
    # as many labelled steps, so two thirds and half of the full profile's demonstrations give more data.
    "full-long": Profile(seeds=10, budgets={LONG_TASKS[0]: (144, 24), LONG_TASKS[1]: (144, 24)}, tasks=LONG_TASKS),
}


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
