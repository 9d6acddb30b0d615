"""A teaching session: Algorithm 1 run one live episode at a time, in a folder that survives any crash.

The session owns everything that must not be lost — the schedule, the demonstrations, the policies — and the
studio (r2bc.studio) only shows it and feeds it input; ``r2bc train --demos`` reads a joint session's
demonstrations. Folder layout (every file written atomically, r2bc.storage):

    session.json                     schema, r2bc version, the settings (task, mode, seed, k, networks, ...)
    manifest.jsonl                   append-only: one line per finished or discarded episode, refit and score
    episodes/episode_00012.parquet   each kept demonstration episode (r2bc.storage.episodes), written at its end
    watch/watch_00003.parquet        each watch-and-intervene episode, with its takeovers
    deployments/deployment_00000.parquet  deployment logs imported (r2bc teach --import-deployment): their
                                     takeovers are demonstrations, in every refit from the next one on
    policies/policy_v0004.pt         the policies after each refit (r2bc.policies.save_policy); ensemble_v0004.pt:
                                     the uncertainty rule's networks (r2bc.needs)
    reference.json, meta/info.json   the score's 0 and 1 (random, expert), what the episode files hold
    .page-token                      the page's token (mode 0600): the same link across reruns

Schedule: ``r2bc.methods.Schedule``, the one r2bc train's methods follow (K teacher seats: r2bc.seats; the
uncertainty rule: r2bc.needs). Demonstration e of a session with training seed s starts from the initial state of ``r2bc train``'s episode e of seed s; after every refit due
the policies are refit on their agents' buffers with the same ``fit`` (warm-started, fit index = refits so
far). Joint mode (the demonstrator drives every agent): a decentralized team is refit after every k-th episode
to chart progress. A discarded episode is dropped and its plan repeats: same index, same agent, same start.

Resume: rerunning the command reads the manifest and the files. An episode file without its manifest line
(a crash between the two writes) is recovered; the episode that was in flight is lost and is the next one
played; missing refits are redone (a refit is a deterministic function of the buffer and the previous policy).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import torch

from r2bc.buffer import Buffers
from r2bc.demonstrators import DemonstratorSpec
from r2bc.fit import FitSettings
from r2bc.needs import SESSION_TURNS, UNCERTAINTY, choose, session_ensemble
from r2bc.records import record_from_json, record_to_json
from r2bc.refits import RefitJob, RefitResult
from r2bc.seats import SeatSchedule
from r2bc.policies import DECENTRALIZED, HIDDEN, Team, TeamShape, load_policy, save_policy
from r2bc.storage import deployments, episodes
from r2bc.storage.files import (
    FolderKind,
    append_line,
    open_versioned,
    read_manifest,
    load_torch,
    read_marker,
    repair_manifest,
    save_torch,
)
from r2bc.takeovers import TakeoverBudget
from r2bc.tasks import TRAIN_NAMESPACE, WATCH_NAMESPACE, Task, episode_seed, get_task, observation_size

SESSION = FolderKind("session", "session.json", "r2bc-session/1", "--session")
ROUND_ROBIN, JOINT = "round-robin", "joint"
MODES = (ROUND_ROBIN, JOINT)
#: Settings a later run on the same session may change: the supervisor's budget (each watch episode records
#: the budget it had).
PER_RUN = ("interventions", "intervention_seconds")


def demonstrations(n: int) -> str:
    """'1 demonstration', '3 demonstrations'."""
    return f"{n} demonstration{'' if n == 1 else 's'}"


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
    hidden: tuple = HIDDEN
    fit: FitSettings = field(default_factory=FitSettings)
    expert: Optional[str] = None
    """Expert checkpoint: the score's 1 (default: the one shipped for the task)."""
    demonstrator: DemonstratorSpec = field(default_factory=lambda: DemonstratorSpec("person"))
    interventions: int = TakeoverBudget.count
    """Watch and intervene: takeovers allowed per episode (the paper's deployments: 0, 1 or 2)."""
    intervention_seconds: float = TakeoverBudget.seconds
    """... each lasting at most this long."""
    keep_interventions: bool = False
    """Watch and intervene: the intervened steps join that robot's buffer (flagged as interventions)."""
    teachers: int = 1
    """Teacher seats: K people, each at their own page, each driving their own robot in the same episode."""
    turns: str = ROUND_ROBIN
    """Who is taught next: round-robin (Algorithm 1) or uncertainty (the robot whose bootstrap ensemble
    disagrees most on the latest demonstrations: r2bc.needs)."""

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(self.hidden))
        get_task(self.task)
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; expected one of {', '.join(MODES)}")
        if not self.hidden or any(int(h) != h or h < 1 for h in self.hidden):
            raise ValueError(f"hidden sizes must be whole numbers >= 1, got {list(self.hidden)}")
        self.budget  # checks the takeover budget
        self.schedule  # checks k and the seats
        if self.turns not in SESSION_TURNS:  # weakest needs an expert's labels on states nobody demonstrated
            raise ValueError(f"a session takes turns {' or '.join(SESSION_TURNS)}, not {self.turns!r} (weakest: r2bc train)")
        if self.turns != ROUND_ROBIN and (self.mode != ROUND_ROBIN or self.teachers != 1):
            raise ValueError("--turns uncertainty chooses one robot per episode: it needs --mode round-robin, one teacher")

    @property
    def schedule(self) -> SeatSchedule:
        return SeatSchedule(get_task(self.task).n_agents, self.k, round_robin=self.mode == ROUND_ROBIN,
                            teachers=self.teachers)

    @property
    def budget(self) -> TakeoverBudget:
        return TakeoverBudget(self.interventions, self.intervention_seconds)

    def to_json(self) -> dict:
        # teachers and turns are left out at their defaults: folders written before them open as they were
        return record_to_json(self, omit_defaults=("teachers", "turns"))

    @classmethod
    def from_json(cls, d: dict) -> "SessionConfig":
        return record_from_json(cls, d, "session.json")

    @classmethod
    def of_folder(cls, folder: Path) -> "SessionConfig":
        """The settings an existing session was made with."""
        return cls.from_json(read_marker(folder, SESSION)["config"])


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
    seats: tuple = ()
    """With several teachers: the agent each seat drives (-1: that seat sits this episode out)."""
    need: tuple = ()
    """With the uncertainty rule: every agent's need when this one was chosen (empty: round-robin's turn, or not
    chosen yet: ``drives`` is empty until the refit the episode is due is in)."""


class Session:
    """A session folder and the state of Algorithm 1 in it (see the module docstring)."""

    def __init__(self, folder: Path, config: SessionConfig):
        self.folder, self.config = Path(folder), config
        self.task: Task = get_task(config.task)
        self.obs_dim = observation_size(self.task)
        self.schedule = config.schedule
        if open_versioned(self.folder, SESSION, config.to_json(), may_differ=PER_RUN) is None:
            for sub in ("episodes", "policies"):
                (self.folder / sub).mkdir(exist_ok=True)
            episodes.write_info(self.folder, self.task, self.obs_dim, {"session": config.to_json()})
        self.team = self._new_team()
        self.ensemble = session_ensemble(self.task, config.seed, config.hidden) if config.turns == UNCERTAINTY else None
        self.version = 0
        self.episodes: list[episodes.StoredEpisode] = []  # kept demonstrations, read back, in order
        self.watched = 0
        self.scores: dict[int, dict] = {}
        self._resume()

    @staticmethod
    def progress_of(folder: Path) -> dict:
        """A session's demonstrations, the refits they are due and the scores of its versions, from its manifest alone
        (no episode or policy is read: cheap enough to ask while a studio ticks). None without a session."""
        folder = Path(folder)
        if not (folder / SESSION.marker).exists():
            return None
        config = SessionConfig.of_folder(folder)
        records = read_manifest(folder / "manifest.jsonl")
        demos = len({r["index"] for r in records if r.get("event") == "episode" and r.get("kind") == "demonstration"
                     and r.get("kept")})
        due = config.schedule.refits_due(demos)
        late = [(r.get("timing") or {}).get("tick_late_max_ms") for r in records if r.get("event") == "episode"]
        return {"demos": demos, "refits_due": due,
                "scores": {r["version"]: r for r in records if r.get("event") == "score"},
                "tick_late_max_ms": max((v for v in late if v is not None), default=None)}

    @classmethod
    def open(cls, folder: Path, config: Optional[SessionConfig] = None) -> "Session":
        """The session in ``folder``: created with ``config``, or resumed (``config`` None: as it was made)."""
        return cls(folder, config if config is not None else SessionConfig.of_folder(folder))

    # ---- folder -----------------------------------------------------------------------------------------
    @property
    def manifest_path(self) -> Path:
        return self.folder / "manifest.jsonl"

    def _new_team(self) -> Team:
        return Team(DECENTRALIZED, [self.config.seed], TeamShape.of(self.task), self.config.hidden)

    def episode_path(self, index: int) -> Path:
        return self.folder / "episodes" / f"episode_{index:05d}.parquet"

    def watch_path(self, index: int) -> Path:
        return self.folder / "watch" / f"watch_{index:05d}.parquet"

    def policy_path(self, version: int) -> Path:
        return self.folder / "policies" / f"policy_v{version:04d}.pt"

    def ensemble_path(self, version: int) -> Path:
        return self.folder / "policies" / f"ensemble_v{version:04d}.pt"

    def _resume(self) -> None:
        repair_manifest(self.manifest_path)
        records = read_manifest(self.manifest_path)
        kept = {r["index"] for r in records if r.get("event") == "episode" and r.get("kind") == "demonstration"
                and r.get("kept")}
        for path in sorted((self.folder / "episodes").glob("episode_*.parquet")):
            index = int(path.stem.split("_")[1])
            if index not in kept:  # written, then the process died before the manifest line
                record = episodes.episode_record(path)
                append_line(self.manifest_path, {**record, "event": "episode", "kept": True, "recovered": True})
                kept.add(index)
        for index in range(len(kept)):
            if index not in kept or not self.episode_path(index).exists():
                raise ValueError(f"session {self.folder}: demonstration {index} is missing "
                                 f"({self.episode_path(index).name}); the folder was changed by hand")
            self.episodes.append(episodes.read_episode(self.episode_path(index), self.task))
        self.watched = len(list((self.folder / "watch").glob("watch_*.parquet")))
        self.scores = {r["version"]: r for r in read_manifest(self.manifest_path) if r.get("event") == "score"}
        versions = sorted(int(p.stem.split("_v")[1]) for p in (self.folder / "policies").glob("policy_v*.pt"))
        usable = [v for v in versions if v <= self.schedule.refits_due(self.demos)]
        if usable:
            team, _ = load_policy(self.policy_path(usable[-1]))
            self.team.load_state_dict(team.state_dict())
            self.version = usable[-1]
            if self.ensemble is not None:  # written before its policies: a policy file has its ensemble
                self.ensemble.load_state_dict(load_torch(self.ensemble_path(self.version)))

    # ---- the schedule -----------------------------------------------------------------------------------
    @property
    def demos(self) -> int:
        return len(self.episodes)

    def demos_per_agent(self) -> list[int]:
        counts = [0] * self.task.n_agents
        for ep in self.episodes:
            for a in ep.record["agents"]:
                counts[a] += 1
        return counts

    @property
    def refits_due(self) -> int:
        """Refits Algorithm 1 has made once the session's demonstrations are in."""
        return self.schedule.refits_due(self.demos)

    def next_plan(self, watch: bool = False) -> Plan:
        """The episode to play next (a demonstration, or with ``watch`` a watch-and-intervene episode)."""
        s = self.config.seed
        if watch:
            w = self.watched
            return Plan("watch", w, self.version, (), episode_seed(WATCH_NAMESPACE, s, w), self.version)
        return self.demonstration_plan(self.demos)

    def demonstration_plan(self, e: int) -> Plan:
        """Demonstration ``e``'s plan: its initial state, its round and who drives are fixed by its index."""
        drives, need, N = self.schedule.drives(e), (), self.task.n_agents
        if self.ensemble is not None and e >= N:  # the first round is round-robin: a need needs a fit
            if e < self.demos:
                drives = tuple(self.episodes[e].record["agents"])
            elif self.version < self.schedule.refits_due(e):
                drives = ()  # chosen once the refit it is due is in
            else:
                agent, need = choose(self.ensemble, self.episodes[e - N:e], self.task, self.obs_dim,
                                     self.episodes[e - 1].record["agents"][0])
                drives, need = (agent,), tuple(need)
        return Plan("demonstration", e, self.schedule.round_of(e), drives,
                    episode_seed(TRAIN_NAMESPACE, self.config.seed, e), self.schedule.refits_due(e),
                    self.schedule.seats(e), need)

    # ---- recording --------------------------------------------------------------------------------------
    def record(self, plan: Plan, recorded, source: torch.Tensor, policy_action: torch.Tensor, started: float,
               interventions: list | None = None, demonstrator: str = "", timing: dict | None = None,
               delay: torch.Tensor | None = None) -> dict:
        """Save a finished episode (r2bc.rollout.Episodes of one; atomically, then its manifest line) and add it
        to the buffers. ``delay`` [T, N]: ticks between the state a person saw and the step their input acted
        at; the stored labels are aligned by it (r2bc.storage.episodes.aligned_labels)."""
        record = {"kind": plan.kind, "index": plan.index, "round": plan.round, "agents": list(plan.drives),
                  "mode": self.config.mode if plan.kind == "demonstration" else "watch",
                  "policy_version": self.version, "seed": plan.seed, "task": self.task.name,
                  "demonstrator": demonstrator, "started": started, "ended": time.time(),
                  "steps": int(recorded.alive[0, 0].sum()), "return": float(recorded.returns[0, 0]),
                  "success": bool(recorded.success[0, 0]), "interventions": interventions or [],
                  "timing": timing or {}}
        if plan.seats:
            record["seats"] = list(plan.seats)  # seat j drove agent seats[j]; its pages: the manifest's driver lines
        if plan.need:
            record["need"] = list(plan.need)  # why this robot: every robot's need when it was chosen
        if plan.kind == "watch":
            record["budget"] = {"interventions": self.config.interventions,
                                "seconds": self.config.intervention_seconds}
        table = episodes.episode_table(recorded, plan.index, record, source, policy_action, delay)
        path = self.episode_path(plan.index) if plan.kind == "demonstration" else self.watch_path(plan.index)
        episodes.write_table(path, table)
        append_line(self.manifest_path, {"event": "episode", **record, "kept": True,
                                         "file": str(path.relative_to(self.folder))})
        if plan.kind == "demonstration":
            self.episodes.append(episodes.read_episode(path, self.task))
        else:
            self.watched += 1
        return record

    def discard(self, plan: Plan, started: float, steps: int, reason: str) -> None:
        """Drop the episode in flight: nothing of it enters a buffer, and the same plan is played again."""
        append_line(self.manifest_path, {"event": "episode", "kind": plan.kind, "index": plan.index,
                                         "round": plan.round, "agents": list(plan.drives), "seed": plan.seed,
                                         "kept": False, "reason": reason, "started": started,
                                         "ended": time.time(), "steps": steps})

    def buffer(self, demos: Optional[int] = None) -> Buffers:
        """The first ``demos`` demonstrations (default: all) as every agent's buffer (Buffers of one seed), with
        the takeovers of imported deployments (and of watch episodes with ``keep_interventions``)."""
        chosen = self.episodes[: self.demos if demos is None else demos]
        return episodes.to_demos(chosen + self._extra_episodes(), self.task, self.obs_dim)

    def deployments(self) -> list[Path]:
        return deployments.logs(self.folder / "deployments")

    def import_deployment(self, log: Path) -> dict:
        """Copy an ``r2bc deploy`` log into the session: the supervisor's takeovers (executed actions in the
        states the robots were in) become demonstrations of the robots taken over (the manifest's line)."""
        return deployments.import_log(Path(log), self.folder, self.task, self.obs_dim, self.manifest_path)

    def _extra_episodes(self) -> list[episodes.StoredEpisode]:
        """What the buffers hold besides the demonstrations, after them: kept takeovers of watch episodes (with
        ``keep_interventions``), then imported deployments cut to the task's horizon (those with a takeover)."""
        T, read = self.task.horizon, lambda p: episodes.read_episode(p, self.task)
        watched = sorted((self.folder / "watch").glob("watch_*.parquet")) if self.config.keep_interventions else []
        out = [ep for ep in map(read, watched) if ep.kept.any()]
        for ep in map(read, self.deployments()):
            out += [ep.steps(t, t + T) for t in range(0, ep.kept.shape[0], T) if ep.kept[t : t + T].any()]
        return out

    # ---- refits and scores ------------------------------------------------------------------------------
    def refit_job(self) -> Optional[RefitJob]:
        """What the refit worker needs for the next refit that is due, or None when the policies are current."""
        if self.version >= self.refits_due:
            return None
        v = self.version + 1
        demos = self.schedule.demos_for_refit(v)
        extra = self._extra_episodes()
        return RefitJob(version=v, fit_index=self.version, demos=demos, shape=self.team.shape, seed=self.config.seed,
                        hidden=self.config.hidden, team=self.team.state_dict(),
                        demo_files=tuple(str(self.episode_path(ep.record["index"])) for ep in self.episodes[:demos]),
                        extra=episodes.to_demos(extra, self.task, self.obs_dim).state_dict() if extra else None,
                        fit=self.config.fit, session=str(self.folder), task=self.task.name,
                        ensemble=self.ensemble.state_dict() if self.ensemble is not None else None)

    def apply_refit(self, result: RefitResult) -> None:
        """Swap in the refitted policies (between episodes) and save them."""
        if result.version != self.version + 1:
            raise ValueError(f"refit {result.version} arrived while the session is at version {self.version}")
        team = self._new_team()
        team.load_state_dict(result.team)
        if self.ensemble is not None:
            save_torch(self.ensemble_path(result.version), result.ensemble)
            self.ensemble.load_state_dict(result.ensemble)
        save_policy(self.policy_path(result.version), team, self.task,
                    method="r2bc" if self.config.mode == ROUND_ROBIN else "dec_jbc", version=result.version,
                    demos=result.demos, session=str(self.folder))
        self.team, self.version = team, result.version
        append_line(self.manifest_path, {"event": "refit", "version": self.version, "demos": result.demos,
                                         "steps": result.steps, "seconds": result.seconds,
                                         "train_loss": result.train_loss, "holdout_loss": result.holdout_loss})

    def record_score(self, score: dict) -> None:
        self.scores[score["version"]] = score
        append_line(self.manifest_path, {"event": "score", **score})

    def note(self, event: str, **fields) -> None:
        """A line in the manifest about the session itself (which page drives, ...)."""
        append_line(self.manifest_path, {"event": event, "time": time.time(), **fields})

    def unscored_versions(self) -> list[int]:
        return [v for v in range(1, self.version + 1) if v not in self.scores]
