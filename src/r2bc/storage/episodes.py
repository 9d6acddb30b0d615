"""Episodes on disk in an open columnar format: one Parquet file per episode, one row per agent-step.

    <folder>/meta/info.json            what the columns mean, the task's shapes and units, the r2bc version
    <folder>/episodes/episode_00012.parquet

Columns (``COLUMNS``): episode, agent, step, observation [O], action [A] (executed), label [A] (the
demonstrator's answer, what BC trains on), policy_action [A] (what the learned policy would have done; NaN
where none ran), kept (the label is in the agent's buffer), source (who drove: demonstrator, policy or
intervention), reward (the team reward of that step), and where a person drove, delay (``DELAY``). Only steps
up to the episode's first ``done`` are stored.

**Labels are what the person did while seeing that step.** Over a link with delay, the input applied at step t
was made while the page showed an earlier step (each input names the tick it saw): ``delay`` = t minus that
tick. A row's ``action`` is what was applied at its step; its ``label`` is the person's input made while seeing
its step (``aligned_labels``, the one rule): the label of step s is the applied input of the last driven step t
with t - delay[t] <= s — the newest decision the person had made by the time they saw s, so the label of step 30
is the input made while step 30 was shown. After the last input of a drive, its last input stays the label.
Every reader (the buffers, r2bc eval, an export) gets the pairs aligned without knowing the rule. Each file also carries its episode's record (round, agents, seed, mode, policy version, timestamps,
interventions) as JSON in the Parquet key-value metadata under ``r2bc``. Any Parquet reader opens them
(pandas.read_parquet, polars, DuckDB); ``read_episode`` reads one back as a ``StoredEpisode`` and ``to_demos``
turns a list of them into r2bc's buffers. Deployment logs (r2bc.storage.deployments) use the same columns.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from r2bc import __version__
from r2bc.buffer import Buffers
from r2bc.data import Episodes
from r2bc.storage.files import atomic_write, write_json
from r2bc.tasks import Task

FORMAT = "r2bc-demos/1"
SOURCES = ("demonstrator", "policy", "intervention")
COLUMNS = {
    "episode": "demonstration index: its initial state is the episode-th training episode of the session's seed",
    "agent": "agent index (0-based)",
    "step": "control step within the episode (step * dt seconds from its start)",
    "observation": "the agent's local observation before acting",
    "action": "the action executed (clamped to the task's bounds)",
    "label": "the demonstrator's action in that state: what behavior cloning trains on",
    "policy_action": "what the learned policy would have done (NaN where no policy ran)",
    "kept": "the label is in the agent's demonstration buffer",
    "source": "who drove the agent at that step: demonstrator, policy or intervention",
    "reward": "the team reward of that step",
}


DELAY = ("ticks between the state the person saw when making the applied input and the step it was applied at "
         "(0 where the demonstrator answered the step's own state or no person drove)")


def aligned_labels(label: torch.Tensor, delay: torch.Tensor, driven: torch.Tensor) -> torch.Tensor:
    """label [T, N, A] as applied, delay [T, N] (ticks), driven [T, N] -> the labels paired with the states
    their maker saw (module docstring). Rows not driven, and every row where ``delay`` is 0, are unchanged."""
    T = label.shape[0]
    out = label.clone()
    steps = torch.arange(T)
    for n in range(label.shape[1]):
        rows = steps[driven[:, n]]
        if len(rows) == 0 or not delay[rows, n].any():
            continue
        seen = rows - delay[rows, n].long()  # the step each applied input's maker saw
        seen = torch.cummax(seen, 0).values  # the page shows newer states only
        # for each driven step s: the last driven row whose input was made seeing a step <= s
        last = torch.searchsorted(seen, rows, right=True) - 1
        out[rows, n] = label[rows[last.clamp(min=0)], n]
    return out


def _vectors(values: np.ndarray, width: int) -> pa.Array:
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1).astype(np.float32)), width)


def episode_table(episodes: Episodes, episode: int, record: dict, source: torch.Tensor,
                  policy_action: torch.Tensor | None = None, delay: torch.Tensor | None = None) -> pa.Table:
    """One recorded episode (Episodes of one group, one episode) as a table. ``source`` [T, N] holds indices
    into ``SOURCES``; ``policy_action`` [T, N, A] (optional); ``delay`` [T, N] ticks (a person over a link: the
    labels are aligned to what they saw, ``aligned_labels``)."""
    alive = episodes.alive[0, 0]
    T = int(alive.sum())
    obs, action, label = episodes.obs[0, 0, :T], episodes.action[0, 0, :T], episodes.label[0, 0, :T]
    if delay is not None:
        label = aligned_labels(label, delay[:T], source[:T] != SOURCES.index("policy"))
    N, O, A = obs.shape[1], obs.shape[2], action.shape[2]
    if policy_action is None:
        policy_action = torch.full_like(action, float("nan"))
    steps, agents = np.meshgrid(np.arange(T), np.arange(N), indexing="ij")
    columns = {
        "episode": pa.array(np.full(T * N, episode, dtype=np.int32)),
        "agent": pa.array(agents.reshape(-1).astype(np.int16)),
        "step": pa.array(steps.reshape(-1).astype(np.int16)),
        "observation": _vectors(obs.numpy(), O),
        "action": _vectors(action.numpy(), A),
        "label": _vectors(label.numpy(), A),
        "policy_action": _vectors(policy_action[:T].numpy(), A),
        "kept": pa.array(episodes.keep[0, 0, :T].reshape(-1).numpy()),
        "source": pa.DictionaryArray.from_arrays(pa.array(source[:T].reshape(-1).numpy().astype(np.int8)),
                                                 pa.array(SOURCES)),
        "reward": pa.array(np.repeat(episodes.reward[0, 0, :T].numpy().astype(np.float32), N)),
    }
    if delay is not None:
        columns["delay"] = pa.array(delay[:T].reshape(-1).numpy().astype(np.int16))
    table = pa.table(columns)
    return table.replace_schema_metadata({"r2bc": json.dumps({"format": FORMAT, "r2bc_version": __version__,
                                                              **record})})


def write_table(path: Path, table: pa.Table) -> None:
    """Write a table atomically (r2bc.storage.files.atomic_write)."""
    atomic_write(path, lambda p: pq.write_table(table, p))


def episode_record(path: Path) -> dict:
    """The episode's record stored in the file's metadata."""
    meta = pq.read_schema(path).metadata or {}
    if b"r2bc" not in meta:
        raise ValueError(f"{path} is not an r2bc episode file (no r2bc metadata)")
    return json.loads(meta[b"r2bc"])


@dataclass(frozen=True)
class StoredEpisode:
    """One episode file read back, as dense tensors over the steps it holds (T: up to its first ``done``)."""

    obs: torch.Tensor
    """[T, N, O]"""
    action: torch.Tensor
    """[T, N, A] executed"""
    label: torch.Tensor
    """[T, N, A] the demonstrator's answer"""
    policy_action: torch.Tensor
    """[T, N, A] what the learned policy would have done (NaN where none ran)"""
    kept: torch.Tensor
    """[T, N] bool: in the agent's buffer"""
    source: torch.Tensor
    """[T, N] index into SOURCES"""
    reward: torch.Tensor
    """[T]"""
    record: dict
    """The episode's record: round, agents, seed, mode, policy version, timestamps, interventions, ..."""
    delay: torch.Tensor | None = None
    """[T, N] ticks between the state seen and the step applied (``DELAY``); None in files without it"""

    def __post_init__(self):
        T, N = self.kept.shape
        for name in ("obs", "action", "label", "policy_action", "source"):
            if tuple(getattr(self, name).shape[:2]) != (T, N):
                raise ValueError(f"StoredEpisode.{name} has shape {tuple(getattr(self, name).shape)}, expected "
                                 f"leading dims {(T, N)}")

    def steps(self, start: int, stop: int) -> "StoredEpisode":
        """Steps [start, stop) of the episode, with the same record."""
        cut = lambda t: t[start:stop]
        return StoredEpisode(cut(self.obs), cut(self.action), cut(self.label), cut(self.policy_action),
                             cut(self.kept), cut(self.source), cut(self.reward), self.record,
                             None if self.delay is None else cut(self.delay))


def read_episode(path: Path, task: Task) -> StoredEpisode:
    """One episode file (or deployment log) as a ``StoredEpisode``."""
    table = pq.read_table(path)
    record = episode_record(path)
    N = task.n_agents
    T = len(table) // N
    step = table.column("step").to_numpy().reshape(T, N)
    agent = table.column("agent").to_numpy().reshape(T, N)
    if not (step == np.arange(T)[:, None]).all() or not (agent == np.arange(N)[None, :]).all():
        raise ValueError(f"{path}: rows are not one per agent and step in order")

    def vectors(name):
        col = table.column(name).combine_chunks()
        return torch.from_numpy(col.flatten().to_numpy(zero_copy_only=False).reshape(T, N, -1).copy())

    source_col = table.column("source").combine_chunks()
    return StoredEpisode(
        obs=vectors("observation"), action=vectors("action"), label=vectors("label"),
        policy_action=vectors("policy_action"),
        kept=torch.from_numpy(table.column("kept").to_numpy(zero_copy_only=False).reshape(T, N).copy()),
        source=torch.from_numpy(source_col.indices.to_numpy().reshape(T, N).astype(np.int64)),
        reward=torch.from_numpy(table.column("reward").to_numpy().reshape(T, N)[:, 0].copy()), record=record,
        delay=(torch.from_numpy(table.column("delay").to_numpy().reshape(T, N).astype(np.int64))
               if "delay" in table.column_names else None))


def to_demos(episodes: list[StoredEpisode], task: Task, obs_dim: int) -> Buffers:
    """Stored episodes as one buffer of one seed: Buffers [1, E, horizon, ...]."""
    E, T, N, A = len(episodes), task.horizon, task.n_agents, task.action_dim
    obs, label = torch.zeros(1, E, T, N, obs_dim), torch.zeros(1, E, T, N, A)
    keep = torch.zeros(1, E, T, N, dtype=torch.bool)
    for e, ep in enumerate(episodes):
        steps = ep.obs.shape[0]
        obs[0, e, :steps], label[0, e, :steps], keep[0, e, :steps] = ep.obs, ep.label, ep.kept
    return Buffers(obs, label, keep)


def write_info(folder: Path, task: Task, obs_dim: int, extra: dict | None = None) -> None:
    """meta/info.json: the versioned description of the episode files."""
    info = {"format": FORMAT, "r2bc_version": __version__, "task": task.name, "n_agents": task.n_agents,
            "obs_dim": obs_dim, "action_dim": task.action_dim, "action_low": task.action_low,
            "action_high": task.action_high, "action_units": task.action_units, "dt": task.dt,
            # agents that differ: each one's (low, high, names); its actions are the first of action_dim, the rest 0
            **({"agent_actions": task.agent_actions} if task.mixed_actions else {}),
            "horizon": task.horizon, "sources": list(SOURCES), "columns": {**COLUMNS, "delay": DELAY},
            **(extra or {})}
    write_json(Path(folder) / "meta" / "info.json", info)
