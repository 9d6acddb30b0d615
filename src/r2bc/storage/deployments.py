"""Deployment logs: every tick of every robot of one ``r2bc deploy`` run, in the episodes' Parquet columns.

    <export folder>/deployments/deployment_00003.parquet

The columns are the demonstrations' (r2bc.storage.episodes: observation, action, label, policy_action, kept,
source, ...) plus time, pose, the filtered command, which takeover (if any) drove the robot and the budget left,
and what the replay draws besides the robots (each robot's goal, or the box and its goal). kept marks the
supervisor's steps, so a log reads like a session, replays from its poses, and its takeovers become
demonstrations (``r2bc teach --import-deployment``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from r2bc import __version__
from r2bc.storage.episodes import COLUMNS, SOURCES, write_table
from r2bc.tasks.robots.observe import Reading

DEPLOYMENT_FORMAT = "r2bc-deployment/1"


@dataclass(frozen=True)
class Tick:
    """One control period of a deployment, as the loop logs it (metres and seconds; actions in task units)."""

    tick: int
    time: float
    reading: Reading
    """What the link reported."""
    obs: np.ndarray
    """[N, O] every robot's observation."""
    policy: np.ndarray
    """[N, A] what the policies asked for."""
    executed: np.ndarray
    """[N, A] what was asked of the robots (the supervisor's action where it drove)."""
    command: np.ndarray
    """[N, 2] (m/s, rad/s) after the safety filter: what was sent."""
    supervised: Optional[int]
    """The robot the supervisor drove this tick, if any."""
    takeover: Optional[int]
    """That takeover's id."""
    budget_left: int
    stale: np.ndarray = None
    """[N] bool: the robots whose pose the safety filter did not trust this tick (stopped)."""


def next_log(folder: Path) -> Path:
    """``folder/deployment_NNNNN.parquet``: the next free name (a deployment never overwrites another)."""
    folder = Path(folder)
    taken = [int(p.stem.split("_")[1]) for p in folder.glob("deployment_*.parquet") if p.stem.split("_")[1].isdigit()]
    return folder / f"deployment_{max(taken, default=-1) + 1:05d}.parquet"


def logs(folder: Path) -> list[Path]:
    """The deployment logs in ``folder``, in order."""
    return sorted(Path(folder).glob("deployment_*.parquet"))


def write_log(path: Path, ticks: list[Tick], task, record: dict) -> None:
    """Every tick of every robot, in the demonstrations' Parquet columns plus time, pose and command."""
    import pyarrow as pa

    from r2bc.tasks import observation_size

    N, T = task.n_agents, len(ticks)
    # a run that ended before its first tick still leaves a log (no rows, the same columns, why it ended)
    width = {"obs": (observation_size(task),), "executed": (len(task.action_units),), "policy": (len(task.action_units),),
             "command": (2,), "pos": (2,), "rot": (), "goals": (2,), "ages": ()}
    stack = lambda key: (np.stack([getattr(t, key) for t in ticks]) if T else
                         np.zeros((0, N, *width[key]))).astype(np.float32)  # [T, N, ...]
    reading = lambda key: (np.stack([getattr(t.reading, key) for t in ticks]) if T else
                           np.zeros((0, N, *width[key]))).astype(np.float32)
    supervised = np.array([[t.supervised == i for i in range(N)] for t in ticks])
    vec = lambda a: pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[-1])
    source = np.where(supervised, SOURCES.index("intervention"), SOURCES.index("policy")).astype(np.int8)
    table = pa.table({
        "episode": pa.array(np.zeros(T * N, dtype=np.int32)),
        "agent": pa.array(np.tile(np.arange(N, dtype=np.int16), T)),
        "step": pa.array(np.repeat(np.arange(T, dtype=np.int16), N)),
        "observation": vec(stack("obs")), "action": vec(stack("executed")), "label": vec(stack("executed")),
        "policy_action": vec(stack("policy")), "kept": pa.array(supervised.reshape(-1)),
        "source": pa.DictionaryArray.from_arrays(pa.array(source.reshape(-1)), pa.array(SOURCES)),
        "reward": pa.array(np.zeros(T * N, dtype=np.float32)),
        "time": pa.array(np.repeat(np.array([t.time for t in ticks], dtype=np.float32), N)),
        "pose": vec(np.concatenate([reading("pos"), reading("rot")[..., None]], -1)),
        "command": vec(stack("command")),
        "pose_age": pa.array(reading("ages").reshape(-1)),
        "stale": pa.array(np.array([t.stale for t in ticks], dtype=bool).reshape(-1) if T else np.zeros(0, bool)),
        "intervention": pa.array(np.repeat(np.array([-1 if t.takeover is None else t.takeover for t in ticks],
                                                    dtype=np.int16), N)),
        "budget_left": pa.array(np.repeat(np.array([t.budget_left for t in ticks], dtype=np.int16), N)),
    })
    first = ticks[0].reading if T else None
    if first is not None and first.goals is not None:  # what the replay draws besides the robots: each robot's goal, or the box and its goal
        table = table.append_column("goal", vec(reading("goals")))
    if first is not None and first.box_pos is not None:
        box = np.stack([np.r_[t.reading.box_pos, t.reading.box_rot, t.reading.goal] for t in ticks])
        table = table.append_column("box", vec(np.repeat(box.astype(np.float32), N, axis=0)))
    assert list(table.column_names)[: len(COLUMNS)] == list(COLUMNS)
    meta = {"format": DEPLOYMENT_FORMAT, "r2bc_version": __version__, "task": task.name, "kind": "deployment",
            "steps": T, "units": {"pose": "m, m, rad", "command": "m/s, rad/s", "pose_age": "s", "goal": "m",
                                  "box": "x m, y m, rotation rad, goal x m, goal y m",
                                  "action": list(task.action_units)}, **record}
    write_table(path, table.replace_schema_metadata({"r2bc": json.dumps(meta, default=float)}))


def read_log(path: Path, task) -> tuple[list[Reading], dict]:
    """A deployment log back as the readings it saw (metres; what the replay draws) and its metadata."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    meta = json.loads((table.schema.metadata or {}).get(b"r2bc", b"{}"))
    if meta.get("format") != DEPLOYMENT_FORMAT:
        raise ValueError(f"{path} is not an r2bc deployment log (format {meta.get('format')!r})")
    N = task.n_agents
    T = len(table) // N
    column = lambda name: table.column(name).combine_chunks().flatten().to_numpy().reshape(T, N, -1)
    pose = column("pose").astype(np.float64)
    goal = column("goal").astype(np.float64) if "goal" in table.column_names else None
    box = column("box")[:, 0].astype(np.float64) if "box" in table.column_names else None
    readings = []
    for t in range(T):
        r = Reading(pos=pose[t, :, :2], rot=pose[t, :, 2], vel=np.zeros((N, 2)), ages=np.zeros(N))
        if goal is not None:
            r.goals = goal[t]
        if box is not None:
            r.box_pos, r.box_rot, r.goal = box[t, :2], float(box[t, 2]), box[t, 3:5]
        readings.append(r)
    return readings, meta


def import_log(log: Path, folder: Path, task, obs_dim: int, manifest: Path) -> dict:
    """Copy deployment log ``log`` into session ``folder`` (its deployments/) after checking it is a log of
    ``task`` with observations of ``obs_dim``; the manifest's line for it, appended."""
    import time

    from r2bc.storage.episodes import episode_record, read_episode
    from r2bc.storage.files import append_line, write_bytes

    if not log.is_file():
        raise FileNotFoundError(f"no deployment log {log}")
    meta = episode_record(log)
    if meta.get("format") != DEPLOYMENT_FORMAT:
        raise ValueError(f"{log} is not an r2bc deployment log (format {meta.get('format')!r})")
    if meta.get("task") != task.name:
        raise ValueError(f"{log} is a deployment of {meta.get('task')}, session {folder} teaches {task.name}")
    episode = read_episode(log, task)
    if episode.obs.shape[-1] != obs_dim:
        raise ValueError(f"{log} holds observations of size {episode.obs.shape[-1]}, the session's are {obs_dim}")
    path = write_bytes(next_log(folder / "deployments"), log.read_bytes())
    entry = {"event": "deployment", "file": str(path.relative_to(folder)), "source": str(log),
             "takeovers": len(meta.get("interventions", [])), "steps": int(episode.kept.shape[0]),
             "kept_steps_per_robot": episode.kept.sum(0).tolist(), "time": time.time()}
    append_line(manifest, entry)
    return entry
