"""One experiment: methods x training seeds on one task, into a run folder that resumes after a kill.

Run folder layout (every file written atomically, r2bc.storage; every file says which r2bc version wrote it):
    config.json            schema, r2bc version, the resolved config, the expert checkpoint's hash
    reference.json         random and expert returns on the 50 evaluation episodes (the score's 0 and 1)
    heldout_reference.json the same on the 200 held-out episodes (r2bc.experiment.heldout)
    <method>/state.pt      the method's state after its last step: policies, buffers, results so far
    <method>/policy.pt     the final policies with their task, shapes and version (r2bc.policies.save_policy)
    <method>/results.csv   the method's rows, written at its end (the run's table gathers them)
    <method>/buffers.pt    the final per-agent demonstration buffers: {"seed{s}/agent{n}": {"obs", "label"}}
    <method>/final_episodes.parquet  each seed's score on each episode of both sets at the final budget
    results.csv            long format: task, method, seed, eval_point, demos, labelled_steps, return,
                           normalized_score, success, final_distance, train_loss, test_loss, loss_gap,
                           heldout_return, heldout_score (RESULT_COLUMNS; final_distance: r2bc.tasks.goal_distance
                           at the end; the held-out columns at the final budget only)
    final_episodes.parquet every method's final_episodes
Rerunning the same command on the folder continues where it stopped and ends with the results an
uninterrupted run gives; a folder made with different settings, or by another r2bc version, is refused.

Evaluation points: every ``eval_every`` demonstrations and at the budget. A round-robin method (R2BC and its
variants) gives one demonstration per agent per round, so it is evaluated after the last whole round at or
below each point (``demos`` says where; ``eval_point`` is the point asked for) and never runs past the budget.
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import pandas as pd
import torch
from tqdm import tqdm

from r2bc import __version__
from r2bc.buffer import Buffers
from r2bc.demonstrators import DemonstratorSpec, ExpertDemonstrator
from r2bc.engine import Collect, run_alone, run_lockstep
from r2bc.evaluate import Reference, cached_reference, check_reference, evaluation, saturation_note
from r2bc.experiment import heldout
from r2bc.experiment.scoring import SCORE_COLUMNS, scored_rows
from r2bc.experiment.table import conclusion, format_table
from r2bc.experts import expert_path, load_expert
from r2bc.fit import FitSettings
from r2bc.methods import ROUND_ROBIN, Context, MethodState, Schedule, get_method
from r2bc.policies import HIDDEN, save_policy
from r2bc.records import record_from_json, record_to_json
from r2bc.storage.files import FolderKind, atomic_write, load_torch, open_versioned, save_torch, write_json
from r2bc.tasks import check_device, get_task, observation_size, task_slug

RUN_FOLDER = FolderKind("run folder", "config.json", "r2bc-run/2", "--out")
RESULT_COLUMNS = ["task", "method", "seed", "eval_point", "demos", *SCORE_COLUMNS, "heldout_return", "heldout_score"]
#: Methods that train on a fixed set of joint demonstrations, and so can train on a recorded session.
OFFLINE_METHODS = ("jbc", "dec_jbc")


@dataclass(frozen=True)
class RunConfig:
    task: str = "navigation"
    methods: tuple = ("r2bc", "jbc", "dec_jbc")
    budget: int = 96
    """Demonstration episodes per training seed (an R2BC episode demonstrates one agent, a JBC one all; default
    96, or with ``session`` every demonstration of the session)."""
    seeds: int = 3
    """Training seeds 0..seeds-1, run as one batch."""
    eval_every: int = 24
    """Demonstrations between two evaluations on the 50 evaluation episodes."""
    k: int = 1
    """R2BC update frequency: every policy is refit after every k-th round."""
    hidden: tuple = HIDDEN
    fit: FitSettings = field(default_factory=FitSettings)
    expert: Optional[str] = None
    """Expert checkpoint (default: the one shipped for the task): the score's 1, and the demonstrator unless
    ``demonstrator`` says otherwise."""
    demonstrator: DemonstratorSpec = field(default_factory=DemonstratorSpec)
    """Who demonstrates: the expert (default), VMAS's heuristic, either seen through a simulated person's
    imperfections."""
    session: Optional[str] = None
    """A joint studio session (r2bc teach --mode joint) whose recorded demonstrations JBC and decentralized
    JBC train on, instead of demonstrations collected now; every training seed trains on the same ones."""
    device: str = "cpu"
    """Where VMAS simulates and the fits train (``cuda``). A GPU's initial states are other draws than the CPU's
    (its own generator), so a run folder keeps the device it was begun on."""
    turns: str = ROUND_ROBIN
    """R2BC's turn rule (r2bc.turns): round-robin (Algorithm 1), uncertainty (the agent whose bootstrap
    ensemble disagrees most) or weakest (the agent furthest from the expert: analysis only)."""
    teachers: int = 1
    """R2BC with K simulated teachers, each driving its own agent in the same episode (r2bc.turns)."""

    def __post_init__(self):
        object.__setattr__(self, "methods", tuple(self.methods))
        object.__setattr__(self, "hidden", tuple(self.hidden))
        task = get_task(self.task)
        for m in self.methods:
            get_method(m)
        if len(set(self.methods)) != len(self.methods):
            raise ValueError(f"methods listed twice: {list(self.methods)}")
        if not self.hidden or any(int(h) != h or h < 1 for h in self.hidden):
            raise ValueError(f"hidden sizes must be whole numbers >= 1, got {list(self.hidden)}")
        if self.budget < task.n_agents:
            raise ValueError(f"budget {self.budget} is smaller than one round ({task.n_agents} demonstrations, "
                             f"one per agent of {task.name})")
        if self.seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {self.seeds}")
        if self.eval_every < 1:
            raise ValueError(f"eval_every must be >= 1, got {self.eval_every}")
        Schedule(task.n_agents, self.k)  # checks k
        check_device(self.device)
        self._check_turns(task)
        if self.demonstrator.kind == "person":
            raise ValueError("a person demonstrates in the studio (r2bc teach); r2bc train runs the expert, the "
                             "heuristic or a simulated person")
        if self.session is not None:
            online = [m for m in self.methods if m not in OFFLINE_METHODS]
            if online:
                raise ValueError(f"{', '.join(online)} collect their demonstrations as they learn; with --demos give "
                                 f"{' or '.join(OFFLINE_METHODS)} (train R2BC on a person in the studio: r2bc teach)")
        round_robin = [m for m in self.methods if get_method(m).round_robin]
        if round_robin and self.eval_every < task.n_agents:
            raise ValueError(f"eval_every {self.eval_every} is shorter than one round of {', '.join(round_robin)} "
                             f"({task.n_agents} demonstrations on {task.name}, one per agent); use "
                             f"--eval-every {task.n_agents} or more")

    def _check_turns(self, task) -> None:
        if self.turns == ROUND_ROBIN and self.teachers == 1:
            return
        from r2bc.turns import check_rule  # imported only by the runs that use it
        check_rule(self.turns)
        if "r2bc" not in self.methods:
            raise ValueError(f"--turns and --teachers change how R2BC is taught; methods {', '.join(self.methods)} "
                             "do not include r2bc")
        if not 1 <= self.teachers <= task.n_agents:
            raise ValueError(f"teachers must be between 1 and the number of agents ({task.n_agents}), got {self.teachers}")
        if self.teachers > 1 and self.turns != ROUND_ROBIN:
            raise ValueError(f"several teachers take their turns round-robin; --teachers {self.teachers} with "
                             f"--turns {self.turns} is not a schedule r2bc has")

    def eval_points(self) -> list[int]:
        return sorted(set(range(self.eval_every, self.budget + 1, self.eval_every)) | {self.budget})

    def method_points(self, name: str) -> dict[int, list[int]]:
        """Where method ``name`` is evaluated: {demonstrations given: [evaluation points it stands for]}."""
        method, task = get_method(name), get_task(self.task)
        plan: dict[int, list[int]] = {}
        for point in self.eval_points():
            plan.setdefault(method.reachable(task, point), []).append(point)
        return plan

    def default_name(self) -> str:
        turns = (f"-{self.turns}" if self.turns != ROUND_ROBIN else "") + (f"-t{self.teachers}" if self.teachers > 1 else "")
        return f"{task_slug(get_task(self.task))}-{'+'.join(self.methods)}-b{self.budget}-s{self.seeds}{turns}"

    def to_json(self) -> dict:
        return record_to_json(self)

    @classmethod
    def from_json(cls, d: dict) -> "RunConfig":
        return record_from_json(cls, d, "config.json")


def open_run_folder(config: RunConfig, folder: Path, expert_sha256: str = "") -> None:
    """Create the folder, or check that an existing one belongs to this config (and this expert checkpoint,
    by content). Refuses foreign folders."""
    saved = open_versioned(folder, RUN_FOLDER, config.to_json(), extra={"expert_sha256": expert_sha256})
    if saved is not None and saved.get("expert_sha256", expert_sha256) != expert_sha256:
        raise ValueError(f"run folder {folder} was made with another expert checkpoint (its content changed); "
                         f"use another --out")


def prepare_run(config: RunConfig, folder: Path, accept_weak_expert: bool = False):
    """Open (or check) the run folder and measure its reference: (task, expert, demonstrator, reference).
    Idempotent: every unit of a distributed sweep calls it, after the driver did once. An expert no better
    than random or standing still is refused before anything is written (``accept_weak_expert``: used anyway)."""
    folder = Path(folder)
    task = get_task(config.task)
    expert = load_expert(task, config.expert, obs_dim=observation_size(task))
    demonstrator = config.demonstrator.build(task, expert)
    for name in config.methods:
        get_method(name).check_demonstrator(demonstrator)
    expert_file = Path(config.expert) if config.expert else expert_path(task)
    ref_file = folder / "reference.json"
    if ref_file.exists():
        ref = Reference(**json.loads(ref_file.read_text()))
    else:
        # the same 50 episodes give the same numbers: measured once per expert, kept beside it
        ref = cached_reference(task, expert, expert_file, device=config.device)
        check_reference(ref, task, accept_weak_expert)  # once, when the folder begins: a resume goes on as begun
    open_run_folder(config, folder, hashlib.sha256(expert_file.read_bytes()).hexdigest())
    if not ref_file.exists():
        write_json(ref_file, asdict(ref))
    return task, expert, demonstrator, ref


def _context(config: RunConfig, task, expert, demonstrator) -> Context:
    ctx = Context(task, demonstrator, list(range(config.seeds)), budget=config.budget,
                  k=config.k, hidden=config.hidden, fit_settings=config.fit, expert=ExpertDemonstrator(expert),
                  device=config.device, turns=config.turns)
    if config.teachers > 1:
        from r2bc.turns import seat_demonstrators
        ctx.seats = seat_demonstrators(config.demonstrator, task, expert, config.teachers)
    ctx.cache["expert_file"] = Path(config.expert) if config.expert else expert_path(task)  # its references
    if config.session is not None:
        ctx.cache["joint_demos"] = recorded_joint_demos(Path(config.session), task, config.budget, config.seeds)
    return ctx


def run_experiment(config: RunConfig, folder: Path, progress: bool = True,
                   accept_weak_expert: bool = False) -> pd.DataFrame:
    """Run (or resume) every method of ``config`` and return the long results table."""
    folder = Path(folder)
    task, expert, demonstrator, ref = prepare_run(config, folder, accept_weak_expert)
    note = saturation_note(task.name, ref.expert_return, ref.random_return, ref.still_return)
    if note:
        print(note, file=sys.stderr)
    ctx = _context(config, task, expert, demonstrator)  # JBC and decentralized JBC share its joint demonstrations
    # every method in lockstep: each round's episodes and each evaluation of every method one VMAS batch
    run_lockstep(task, [_run_method(ctx, config, name, folder / name, ref, progress) for name in config.methods],
                 config.device)
    results = collect_results(config, folder)
    if progress:
        scale = (f"normalized score, 0 = random ({ref.random_return:.3f}), 1 = expert ({ref.expert_return:.3f})"
                 if ref.expert_return != ref.random_return else
                 f"no normalized score (expert and random both return {ref.expert_return:.3f})")
        print(f"\n{task.name}: {scale}, demonstrator: {demonstrator.name}")
        print(format_table(results))
        print("\n" + conclusion(results, folder))
    return results


def run_one_method(config: RunConfig, folder: Path, name: str) -> list[dict]:
    """One method of ``config`` alone (a unit of a distributed sweep): the rows it gives are those it gives
    beside the others (every method draws from its own seeded streams; tests/test_run.py checks it)."""
    task, expert, demonstrator, ref = prepare_run(config, folder)
    steps = _run_method(_context(config, task, expert, demonstrator), config, name, Path(folder) / name, ref, False)
    return run_alone(task, steps, config.device)


def task_folder(folder: Path, task: str) -> Path:
    """A task's run folder in a sweep folder (its name, made safe for a file system)."""
    return Path(folder) / task_slug(get_task(task))


def method_done(folder: Path, name: str) -> bool:
    """The method's rows are final (written at its end, after its policy and buffers)."""
    return (Path(folder) / name / "results.csv").exists()


def collect_results(config: RunConfig, folder: Path) -> pd.DataFrame:
    """The run's table from its methods' finished rows, in the config's method order; written to results.csv."""
    folder = Path(folder)
    parts = [pd.read_csv(folder / name / "results.csv") for name in config.methods if method_done(folder, name)]
    results = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=RESULT_COLUMNS)
    atomic_write(folder / "results.csv", lambda p: results.to_csv(p, index=False))
    heldout.gather([folder / name / heldout.FILE for name in config.methods if method_done(folder, name)],
                   folder / heldout.FILE)
    return results


def recorded_joint_demos(folder: Path, task, budget: int, n_seeds: int) -> Buffers:
    """The first ``budget`` demonstrations of a joint studio session, as every training seed's buffer."""
    from r2bc.session import JOINT, Session  # only a run on a session loads the studio's sessions

    session = Session.open(folder)
    if session.config.task != task.name:
        raise ValueError(f"session {folder} is a {session.config.task} session, not {task.name}")
    if session.config.mode != JOINT:
        raise ValueError(f"session {folder} holds {session.config.mode} demonstrations (one robot each); JBC and "
                         f"decentralized JBC need joint ones (r2bc teach --mode joint)")
    if session.demos < budget:
        raise ValueError(f"session {folder} holds {session.demos} demonstrations, budget asks for {budget}")
    buffer = session.buffer(budget)
    expand = lambda t: t.expand(n_seeds, *t.shape[1:]).clone()
    return Buffers(expand(buffer.obs), expand(buffer.label), expand(buffer.keep))


def session_run(folder: Path) -> dict:
    """What ``r2bc train --demos FOLDER`` takes from a session: its task, its expert and how many
    demonstrations it holds (the default budget)."""
    from r2bc.session import Session, SessionConfig
    config = SessionConfig.of_folder(folder)
    return {"task": config.task, "expert": config.expert, "budget": Session(folder, config).demos}


def _run_method(ctx: Context, config: RunConfig, name: str, out: Path, ref: Reference, progress: bool):
    """Run (or resume) one method to its budget, checkpointing after every step: rows, policies, buffers (a
    generator of r2bc.engine: it asks for its episodes and fits; it returns the method's rows)."""
    method, steps = get_method(name), get_method(name).steps
    if name == "r2bc" and (ctx.turns != ROUND_ROBIN or ctx.seats is not None):  # R2BC under a turn rule
        from r2bc.turns import schedule_of  # imported only by the runs that use it: its code is not in the others'
        steps = schedule_of(ctx).steps
    out.mkdir(parents=True, exist_ok=True)
    team = ctx.new_team(method.team_kind)
    saved = load_torch(out / "state.pt")
    state, rows = ctx.start(), []
    if saved is not None:
        state, rows = MethodState.from_dict(saved), saved["rows"]
        team.load_state_dict(saved["team"])
    plan = config.method_points(name)
    targets = sorted(plan)
    bar = tqdm(total=targets[-1], initial=state.demos, desc=f"{ctx.task.name} {name}", unit="demo",
               disable=not progress, leave=True)
    final = saved.get("final_returns") if saved is not None else None
    while state.demos < targets[-1]:
        target = next(p for p in targets if p > state.demos)
        before = state.demos
        state = yield from steps(ctx, state, team, target)
        if state.demos in plan:
            here, returns = yield from _evaluate_rows(ctx, name, team, state, ref)
            if state.demos == targets[-1]:  # the final policies: the held-out episodes too
                final = {heldout.PAPER: returns, heldout.HELDOUT: (yield from heldout.score_final(ctx, team))}
                held = heldout.row_columns(final[heldout.HELDOUT], _heldout_ref(ctx, out.parent))
                here = [{**row, **columns} for row, columns in zip(here, held)]
            new_rows = [{**row, "eval_point": point} for point in plan[state.demos] for row in here]
            rows = rows + new_rows
            bar.set_postfix(score=f"{sum(r['normalized_score'] for r in new_rows) / len(new_rows):.2f}")
        save_torch(out / "state.pt", {**state.to_dict(), "rows": rows, "team": team.state_dict(),
                                      "final_returns": final, "r2bc_version": __version__})
        _note_progress(out, state.demos)
        bar.update(state.demos - before)
    bar.close()
    save_policy(out / "policy.pt", team, ctx.task, method=name)
    save_torch(out / "buffers.pt", _agent_buffers(ctx, state.buffer))
    if final is not None:
        refs = {heldout.PAPER: ref, heldout.HELDOUT: _heldout_ref(ctx, out.parent)}
        heldout.write_table(out / heldout.FILE, heldout.episode_table(ctx.task.name, name, ctx.seeds, state.demos,
                                                                      final, refs))
    table = pd.DataFrame(rows, columns=RESULT_COLUMNS)
    atomic_write(out / "results.csv", lambda p: table.to_csv(p, index=False))
    return rows


PROGRESS = "progress.json"


def _note_progress(out: Path, demos: int) -> None:
    """``progress.json`` in a method's folder: its demonstrations done, for a sweep showing its progress from
    another process (and anyone who looks). One file per method: on the Ray engine each method of a task runs
    in a process of its own, and one file shared by the task lost their updates."""
    write_json(out / PROGRESS, {"demos": demos})


def progress_of(folder: Path) -> dict:
    """The run folder's demonstrations done per method (empty before its first step)."""
    done = {}
    for path in sorted(Path(folder).glob(f"*/{PROGRESS}")):
        try:
            done[path.parent.name] = int(json.loads(path.read_text())["demos"])
        except (OSError, ValueError, KeyError, TypeError):  # being replaced right now, or not one of ours
            continue
    return done


def _heldout_ref(ctx: Context, folder: Path) -> Reference:
    return heldout.reference_of(folder, ctx.task, ctx.expert.expert, ctx.cache["expert_file"], ctx.device)


def _evaluate_rows(ctx: Context, name: str, team, state: MethodState, ref: Reference):
    """Score the policies on the 50 evaluation episodes (r2bc.experiment.scoring: the score, the paper's loss gap
    and the covariate shift): the rows, and each seed's return on each episode [seeds, 50] (a generator of
    r2bc.engine: it asks for the episodes)."""
    episodes = yield Collect(*evaluation(ctx.task, team.act, len(ctx.seeds), labeller=ctx.expert), phase="evaluation")
    scores = scored_rows(ctx.task, ctx.seeds, team.act, state.buffer, episodes, ref)
    rows = [{"task": ctx.task.name, "method": name, "seed": seed, "demos": state.demos, **score}
            for seed, score in zip(ctx.seeds, scores)]
    return rows, episodes.returns


def _agent_buffers(ctx: Context, buffer: Buffers) -> dict:
    out = {}
    for i, seed in enumerate(ctx.seeds):
        for n in range(ctx.task.n_agents):
            obs, label = buffer.agent_buffer(i, n)
            out[f"seed{seed}/agent{n}"] = {"obs": obs, "label": label}
    return {"schema": "r2bc-buffers/2", "r2bc_version": __version__, "task": ctx.task.name,
            "n_agents": ctx.task.n_agents, "obs_dim": buffer.obs.shape[-1], "action_dim": ctx.task.action_dim,
            "buffers": out}
