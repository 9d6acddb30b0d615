"""A teaching session: Algorithm 1 run one live episode at a time, in a folder that survives any crash.

The session owns everything that must not be lost — the schedule, the demonstrations, the policies — and the
server only shows it and feeds it input. Folder layout (every file written atomically):

    session.json                     schema, r2bc version, the settings (task, mode, seed, k, networks, ...)
    manifest.jsonl                   append-only: one line per finished or discarded episode, refit and score
    episodes/episode_00012.parquet   each kept demonstration episode (r2bc.studio.storage), written at its end
    watch/watch_00003.parquet        each watch-and-intervene episode, with its interventions
    deployments/deployment_00000.parquet  deployment logs imported (r2bc teach --import-deployment): their
                                     takeovers are demonstrations, in every refit from the next one on
    policies/policy_v0004.pt         the policies after each refit (r2bc.policies.save_policy)
    reference.json                   random and expert returns on the 50 evaluation episodes (the score's 0, 1)
    meta/info.json                   what the episode files hold

Schedule (paper section IV, Algorithm 1). Demonstration e of a session with training seed s starts from the
initial state of ``r2bc train``'s episode e of seed s. Round-robin: episode e is round e // N and demonstrates
agent e mod N while the others act with the current policies; after round r every policy is refit on its
agent's buffer if r mod k == 0, with the same ``fit`` (warm-started, fit index = refits so far). Joint: the
demonstrator drives every agent; a decentralized team is refit after every k-th episode to chart progress
(``r2bc train --demos`` trains JBC and decentralized JBC on the episodes). A discarded episode is dropped and
its plan repeats: same index, same agent, same initial state.

Resume: rerunning the command reads the manifest and the files. An episode file without its manifest line
(a crash between the two writes) is recovered; the episode that was in flight is lost and is the next one
played; missing refits are redone (a refit is a deterministic function of the buffer and the previous policy).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import torch

from r2bc import __version__
from r2bc.buffer import Demos
from r2bc.demonstrators import DemonstratorSpec
from r2bc.evaluate import TRAIN_NAMESPACE
from r2bc.fit import FitSettings
from r2bc.policies import DECENTRALIZED, Team, load_policy, save_policy
from r2bc.studio import storage
from r2bc.tasks import Task, episode_seed, get_task, observation_size

SESSION_SCHEMA = "r2bc-session/1"
ROUND_ROBIN, JOINT = "round-robin", "joint"
MODES = (ROUND_ROBIN, JOINT)
#: Watch-and-intervene episodes draw their initial states from their own namespace.
WATCH_NAMESPACE = 4
#: Settings a later run on the same session may change: the supervisor's budget (each watch episode records
#: the budget it had).
PER_RUN = ("interventions", "intervention_seconds")


@dataclass(frozen=True)
class SessionConfig:
    task: str = "navigation"
    mode: str = ROUND_ROBIN
    """round-robin (R2BC: one agent per episode, in turn) or joint (the demonstrator drives every agent)."""
    seed: int = 0
    """The training seed: initial states, network initialisation and minibatches are those of r2bc train's
    seed ``seed``."""
    k: int = 1
    """Update frequency: refit after every k-th round (round-robin) or episode (joint)."""
    hidden: tuple = (64, 64)
    fit: FitSettings = field(default_factory=FitSettings)
    expert: Optional[str] = None
    """Expert checkpoint: the score's 1 (default: the one shipped for the task)."""
    demonstrator: DemonstratorSpec = field(default_factory=lambda: DemonstratorSpec("person"))
    interventions: int = 2
    """Watch and intervene: takeovers allowed per episode (the paper's deployments: 0, 1 or 2)."""
    intervention_seconds: float = 3.0
    """... each lasting at most this long."""
    keep_interventions: bool = False
    """Watch and intervene: the intervened steps join that robot's buffer (flagged as interventions)."""

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(self.hidden))
        get_task(self.task)
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; expected one of {', '.join(MODES)}")
        if self.k < 1:
            raise ValueError(f"k (update frequency) must be >= 1, got {self.k}")
        if not self.hidden or any(int(h) != h or h < 1 for h in self.hidden):
            raise ValueError(f"hidden sizes must be whole numbers >= 1, got {list(self.hidden)}")
        if self.interventions < 0 or not (self.intervention_seconds > 0 and math.isfinite(self.intervention_seconds)):
            raise ValueError("the intervention budget needs a count >= 0 and seconds > 0")

    def to_json(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        d["demonstrator"] = self.demonstrator.to_json()
        return d

    @classmethod
    def from_json(cls, d: dict) -> "SessionConfig":
        d = dict(d)
        d["fit"] = FitSettings(**d["fit"])
        d["demonstrator"] = DemonstratorSpec.from_json(d.get("demonstrator"))
        return cls(**d)


@dataclass(frozen=True)
class Plan:
    """The next episode to play."""

    kind: str
    """demonstration or watch"""
    index: int
    """Demonstration index e (or watch index w): fixes the initial state."""
    round: int
    drives: tuple
    """Agents the demonstrator drives (all of them in joint mode; none in watch mode)."""
    seed: int
    """The initial-state seed (r2bc.tasks.episode_seed)."""
    policy_version: int
    """The policies this episode must be played with (it waits for that refit)."""


def _append_line(path: Path, record: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def repair_manifest(path: Path) -> None:
    """Drop a last line cut short by a crash, so that new lines start on a line of their own."""
    if not path.exists():
        return
    text = path.read_text()
    if not text or text.endswith("\n"):
        return
    head, _, tail = text.rpartition("\n")
    try:
        json.loads(tail)
        fixed = text + "\n"
    except json.JSONDecodeError:
        fixed = head + "\n" if head else ""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(fixed)
    os.replace(tmp, path)


def read_manifest(path: Path) -> list[dict]:
    """The manifest's records; a last line cut short by a crash is ignored."""
    if not path.exists():
        return []
    records = []
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                break  # torn last write
            raise ValueError(f"{path} line {i + 1} is not JSON; the manifest is damaged") from None
    return records


class Session:
    """A session folder and the state of Algorithm 1 in it (see the module docstring)."""

    def __init__(self, folder: Path, config: SessionConfig):
        self.folder, self.config = Path(folder), config
        self.task: Task = get_task(config.task)
        self.obs_dim = observation_size(self.task)
        self._open()
        self.team = self._new_team()
        self.version = 0
        self.episodes: list[dict] = []  # kept demonstrations, read back from their files, in order
        self.watched = 0
        self.scores: dict[int, dict] = {}
        self.refit_log: dict[int, dict] = {}
        self._resume()

    # ---- folder -----------------------------------------------------------------------------------------
    @property
    def manifest_path(self) -> Path:
        return self.folder / "manifest.jsonl"

    def _open(self) -> None:
        folder, config_file = self.folder, self.folder / "session.json"
        if folder.exists() and any(folder.iterdir()) and not config_file.exists():
            raise ValueError(f"{folder} exists but is not an r2bc session (no session.json); choose another --session")
        if config_file.exists():
            try:
                saved = json.loads(config_file.read_text())
            except json.JSONDecodeError:
                raise ValueError(f"{config_file} is corrupt (not JSON)") from None
            if saved.get("schema") != SESSION_SCHEMA:
                raise ValueError(f"{folder} is not an r2bc session of schema {SESSION_SCHEMA}")
            if saved.get("r2bc_version") != __version__:
                raise ValueError(f"session {folder} was made by r2bc {saved.get('r2bc_version')}, this is r2bc "
                                 f"{__version__}: continue it with that version or start another --session")
            mine = self.config.to_json()
            diffs = [f"{k}: session has {saved['config'].get(k)!r}, command line asks {mine[k]!r}"
                     for k in mine if saved["config"].get(k) != mine[k] and k not in PER_RUN]
            if diffs:
                raise ValueError(f"session {folder} was made with other settings ({'; '.join(diffs)}); "
                                 f"use the same settings or another --session")
            return
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "episodes").mkdir(exist_ok=True)
        (folder / "policies").mkdir(exist_ok=True)
        storage.write_info(folder, self.task, self.obs_dim, {"session": self.config.to_json()})
        tmp = config_file.with_name("session.json.tmp")
        tmp.write_text(json.dumps({"schema": SESSION_SCHEMA, "r2bc_version": __version__,
                                   "created": time.time(), "config": self.config.to_json()}, indent=2) + "\n")
        os.replace(tmp, config_file)

    @staticmethod
    def load_config(folder: Path) -> SessionConfig:
        """The settings an existing session was made with."""
        config_file = Path(folder) / "session.json"
        if not config_file.exists():
            raise FileNotFoundError(f"{folder} is not an r2bc session (no session.json)")
        return SessionConfig.from_json(json.loads(config_file.read_text())["config"])

    def _new_team(self) -> Team:
        return Team(DECENTRALIZED, [self.config.seed], self.task.n_agents, self.obs_dim, self.task.action_dim,
                    self.config.hidden, self.task.action_low, self.task.action_high)

    def episode_path(self, index: int) -> Path:
        return self.folder / "episodes" / f"episode_{index:05d}.parquet"

    def watch_path(self, index: int) -> Path:
        return self.folder / "watch" / f"watch_{index:05d}.parquet"

    def policy_path(self, version: int) -> Path:
        return self.folder / "policies" / f"policy_v{version:04d}.pt"

    def _resume(self) -> None:
        repair_manifest(self.manifest_path)
        records = read_manifest(self.manifest_path)
        kept = {r["index"] for r in records if r.get("event") == "episode" and r.get("kind") == "demonstration"
                and r.get("kept")}
        files = sorted((self.folder / "episodes").glob("episode_*.parquet"))
        for path in files:
            index = int(path.stem.split("_")[1])
            if index not in kept:  # written, then the process died before the manifest line
                record = storage.episode_record(path)
                _append_line(self.manifest_path, {**record, "event": "episode", "kept": True, "recovered": True})
                kept.add(index)
        for index in range(len(kept)):
            if index not in kept or not self.episode_path(index).exists():
                raise ValueError(f"session {self.folder}: demonstration {index} is missing "
                                 f"({self.episode_path(index).name}); the folder was changed by hand")
            self.episodes.append(storage.read_episode(self.episode_path(index), self.task))
        self.watched = len(list((self.folder / "watch").glob("watch_*.parquet")))
        for r in read_manifest(self.manifest_path):
            if r.get("event") == "score":
                self.scores[r["version"]] = r
            elif r.get("event") == "refit":
                self.refit_log[r["version"]] = r
        versions = sorted(int(p.stem.split("_v")[1]) for p in (self.folder / "policies").glob("policy_v*.pt"))
        usable = [v for v in versions if v <= self.refits_due(len(self.episodes))]
        if usable:
            team, info = load_policy(self.policy_path(usable[-1]))
            self.team.load_state_dict(team.state_dict())
            self.version = usable[-1]

    # ---- the schedule -----------------------------------------------------------------------------------
    @property
    def n_agents(self) -> int:
        return self.task.n_agents

    @property
    def demos(self) -> int:
        return len(self.episodes)

    def demos_per_agent(self) -> list[int]:
        counts = [0] * self.n_agents
        for ep in self.episodes:
            for a in ep["record"]["agents"]:
                counts[a] += 1
        return counts

    def refits_due(self, demos: int) -> int:
        """Refits Algorithm 1 has made once ``demos`` demonstrations are in: after rounds 0, k, 2k, ... (a
        round is N episodes round-robin, one episode joint)."""
        per_round = self.n_agents if self.config.mode == ROUND_ROBIN else 1
        rounds_done = demos // per_round
        return math.ceil(rounds_done / self.config.k)

    def demos_for_refit(self, version: int) -> int:
        """Demonstrations refit ``version`` (1-based) trains on."""
        per_round = self.n_agents if self.config.mode == ROUND_ROBIN else 1
        return ((version - 1) * self.config.k + 1) * per_round

    def next_plan(self, watch: bool = False) -> Plan:
        """The episode to play next (a demonstration, or with ``watch`` a watch-and-intervene episode)."""
        s = self.config.seed
        if watch:
            w = self.watched
            return Plan("watch", w, self.version, (), episode_seed(WATCH_NAMESPACE, s, w), self.version)
        e = self.demos
        if self.config.mode == ROUND_ROBIN:
            rnd, drives = e // self.n_agents, (e % self.n_agents,)
        else:
            rnd, drives = e, tuple(range(self.n_agents))
        return Plan("demonstration", e, rnd, drives, episode_seed(TRAIN_NAMESPACE, s, e), self.refits_due(e))

    # ---- recording --------------------------------------------------------------------------------------
    def record(self, plan: Plan, episodes, source: torch.Tensor, policy_action: torch.Tensor, started: float,
               interventions: list | None = None, demonstrator: str = "", timing: dict | None = None) -> dict:
        """Save a finished episode (atomically, then its manifest line) and add it to the buffers."""
        alive = episodes.alive[0, 0]
        record = {"kind": plan.kind, "index": plan.index, "round": plan.round, "agents": list(plan.drives),
                  "mode": self.config.mode if plan.kind == "demonstration" else "watch",
                  "policy_version": self.version, "seed": plan.seed, "task": self.task.name,
                  "demonstrator": demonstrator, "started": started, "ended": time.time(),
                  "steps": int(alive.sum()), "return": float(episodes.returns[0, 0]),
                  "success": bool(episodes.success[0, 0]), "interventions": interventions or [],
                  "timing": timing or {}}
        if plan.kind == "watch":
            record["budget"] = {"interventions": self.config.interventions,
                                "seconds": self.config.intervention_seconds}
        table = storage.episode_table(episodes, plan.index, record, source, policy_action)
        path = self.episode_path(plan.index) if plan.kind == "demonstration" else self.watch_path(plan.index)
        storage.write_table(path, table)
        _append_line(self.manifest_path, {"event": "episode", **record, "kept": True,
                                          "file": str(path.relative_to(self.folder))})
        if plan.kind == "demonstration":
            self.episodes.append(storage.read_episode(path, self.task))
        else:
            self.watched += 1
        return record

    def discard(self, plan: Plan, started: float, steps: int, reason: str) -> None:
        """Drop the episode in flight: nothing of it enters a buffer, and the same plan is played again."""
        _append_line(self.manifest_path, {"event": "episode", "kind": plan.kind, "index": plan.index,
                                          "round": plan.round, "agents": list(plan.drives), "seed": plan.seed,
                                          "kept": False, "reason": reason, "started": started,
                                          "ended": time.time(), "steps": steps})

    def buffer(self, demos: Optional[int] = None) -> Demos:
        """The first ``demos`` demonstrations (default: all) as every agent's buffer (Demos of one seed), with
        the takeovers of imported deployments (and of watch episodes with ``keep_interventions``)."""
        episodes = self.episodes[: self.demos if demos is None else demos]
        if self.config.keep_interventions:
            episodes = episodes + self._kept_interventions()
        return storage.to_demos(episodes + self._deployment_takeovers(), self.task, self.obs_dim)

    def deployment_path(self, index: int) -> Path:
        return self.folder / "deployments" / f"deployment_{index:05d}.parquet"

    def deployments(self) -> list[Path]:
        return sorted((self.folder / "deployments").glob("deployment_*.parquet"))

    def import_deployment(self, log: Path) -> dict:
        """Copy an ``r2bc deploy`` log into the session: the supervisor's takeovers (executed actions in the
        states the robots were in) become demonstrations of the robots taken over."""
        from r2bc.robot.deploy import DEPLOYMENT_FORMAT

        log = Path(log)
        if not log.is_file():
            raise FileNotFoundError(f"no deployment log {log}")
        meta = storage.episode_record(log)
        if meta.get("format") != DEPLOYMENT_FORMAT:
            raise ValueError(f"{log} is not an r2bc deployment log (format {meta.get('format')!r})")
        if meta.get("task") != self.task.name:
            raise ValueError(f"{log} is a deployment of {meta.get('task')}, session {self.folder} teaches "
                             f"{self.task.name}")
        episode = storage.read_episode(log, self.task)
        if episode["obs"].shape[-1] != self.obs_dim:
            raise ValueError(f"{log} holds observations of size {episode['obs'].shape[-1]}, the session's are "
                             f"{self.obs_dim}")
        path = self.deployment_path(len(self.deployments()))
        path.parent.mkdir(exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_bytes(log.read_bytes())
        os.replace(tmp, path)
        kept = episode["kept"]
        entry = {"event": "deployment", "file": str(path.relative_to(self.folder)), "source": str(log),
                 "takeovers": len(meta.get("interventions", [])), "steps": int(kept.shape[0]),
                 "kept_steps_per_robot": kept.sum(0).tolist(), "time": time.time()}
        _append_line(self.manifest_path, entry)
        return entry

    def _deployment_takeovers(self) -> list[dict]:
        """Imported deployments as episodes of at most the task's horizon (a deployment may run longer), those
        with a takeover only."""
        out, T = [], self.task.horizon
        for path in self.deployments():
            ep = storage.read_episode(path, self.task)
            for start in range(0, ep["kept"].shape[0], T):
                piece = {k: v[start : start + T] for k, v in ep.items() if k in ("obs", "label", "kept")}
                if piece["kept"].any():
                    out.append(piece)
        return out

    def _kept_interventions(self) -> list[dict]:
        out = []
        for path in sorted((self.folder / "watch").glob("watch_*.parquet")):
            ep = storage.read_episode(path, self.task)
            if ep["kept"].any():
                out.append(ep)
        return out

    # ---- refits and scores ------------------------------------------------------------------------------
    def refit_job(self) -> Optional[dict]:
        """What the refit worker needs for the next refit that is due, or None when the policies are current."""
        if self.version >= self.refits_due(self.demos):
            return None
        v = self.version + 1
        buffer = self.buffer(self.demos_for_refit(v))
        return {"version": v, "fit_index": self.version, "team": self.team.state_dict(),
                "buffer": buffer.state_dict(), "fit": asdict(self.config.fit), "demos": self.demos_for_refit(v)}

    def apply_refit(self, result: dict) -> None:
        """Swap in the refitted policies (between episodes) and save them."""
        if result["version"] != self.version + 1:
            raise ValueError(f"refit {result['version']} arrived while the session is at version {self.version}")
        team = self._new_team()
        team.load_state_dict(result["team"])
        path = self.policy_path(result["version"])
        tmp = path.with_name(path.name + ".tmp")
        save_policy(tmp, team, self.task, method="r2bc" if self.config.mode == ROUND_ROBIN else "dec_jbc",
                    version=result["version"], demos=result["demos"], session=str(self.folder))
        os.replace(tmp, path)
        self.team, self.version = team, result["version"]
        entry = {"event": "refit", "version": self.version, "demos": result["demos"],
                 "steps": result.get("steps"), "seconds": result.get("seconds"),
                 "train_loss": result.get("train_loss"), "holdout_loss": result.get("holdout_loss")}
        self.refit_log[self.version] = entry
        _append_line(self.manifest_path, entry)

    def record_score(self, score: dict) -> None:
        self.scores[score["version"]] = score
        _append_line(self.manifest_path, {"event": "score", **score})

    def unscored_versions(self) -> list[int]:
        return [v for v in range(1, self.version + 1) if v not in self.scores]

    def log(self, event: str, **fields) -> None:
        _append_line(self.manifest_path, {"event": event, "time": time.time(), **fields})
