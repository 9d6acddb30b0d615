"""``r2bc deploy``: exported policies on robots (or the simulated arena) at the control rate, with a supervisor.

Each tick: read the poses from the link, build every robot's observation with r2bc.robot.observe (the function
the simulator used in training), act with the numpy runtime, let the supervisor take over a robot within its
budget (the paper: 0, 1 or 2 takeovers of 3 s, of a robot that looks stuck, the others on their policies),
pass the commands through the safety filter, send them, and log the tick. Whatever ends the run — its end, an
exception, a lost link, Ctrl-C, a stop from the studio's page — the robots are sent zeros.

The supervisor is scripted (``Supervisor``: the most stuck robot, driven by the expert) or the person at the
studio's page (``r2bc deploy --studio``, r2bc.robot.studio). The log (``DIR/deployments/deployment_NNNNN.parquet``)
uses the demonstrations' columns (r2bc.studio.storage: observation, action, label, policy_action, kept, source,
...) plus time, pose, goals or box and the filtered command, so a deployment can be read like a session, replayed
from its poses, and its takeovers used as demonstrations (kept = the supervisor's steps;
``r2bc teach --import-deployment``).
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from r2bc import __version__
from r2bc.robot.links import LinkLost, Reading
from r2bc.robot.safety import SafetyFilter


def reading_to_units(reading: Reading, mpu: float) -> dict:
    """A link's reading (metres) -> the observation builder's world state (VMAS units, batch of one)."""
    import torch

    t = lambda a: torch.tensor(np.asarray(a, dtype=np.float32))[None]
    state = {"pos": t(reading.pos / mpu), "vel": t(reading.vel / mpu), "rot": t(reading.rot)}
    if reading.goals is not None:
        state["goal"] = t(reading.goals / mpu)
    if reading.box_pos is not None:
        state.update(box_pos=t(reading.box_pos / mpu), box_rot=t(np.array(reading.box_rot)).reshape(1),
                     box_vel=t(reading.box_vel / mpu), goal=t(reading.goal / mpu))
    return state


class Observer:
    """Every robot's observation [N, O] from a world state, with the task's own scenario's builder (the very
    function its simulator called in training)."""

    def __init__(self, task):
        if task.make_scenario is None or task.robot is None:
            raise ValueError(f"{task.name} is not a robot task (robot_navigation or block_pushing)")
        self.scenario = task.make_scenario()
        if task.name == "robot_navigation":
            self.scenario.agent_radius = self.scenario.profile.footprint_radius / self.scenario.arena.metres_per_unit

    def __call__(self, state: dict):
        return self.scenario.observe(state)[0]


@dataclass
class Supervisor:
    """A scripted supervisor: when a robot looks stuck — the least progress over the last ``window`` seconds,
    below ``stuck_below`` metres — it takes that robot over for ``seconds``, up to ``budget`` times, driving it
    with ``drive`` (obs [N, O] -> actions [N, A]: e.g. the expert)."""

    budget: int
    seconds: float
    drive: Optional[Callable] = None
    window: float = 3.0
    stuck_below: float = 0.03
    active: Optional[dict] = None
    used: list = field(default_factory=list)

    near_box: float = 0.25
    """Block pushing: a robot this close to the box's centre (m; the box is 0.30 m long) shares its progress."""

    def progress(self, history: list, task) -> np.ndarray:
        """Metres of useful progress per robot over the window. Navigation: toward its own goal. Block pushing:
        toward the box, plus the box's progress toward its goal for the robots at the box (pushing it), so a
        robot spinning in place or driving off is stuck however far it drives."""
        then, now = history[0], history[-1]
        if now.goals is not None:
            return np.linalg.norm(then.pos - then.goals, axis=-1) - np.linalg.norm(now.pos - now.goals, axis=-1)
        to_box = lambda r: np.linalg.norm(r.pos - r.box_pos, axis=-1)
        box = np.linalg.norm(then.box_pos - then.goal) - np.linalg.norm(now.box_pos - now.goal)
        return to_box(then) - to_box(now) + np.where(to_box(now) < self.near_box, box, 0.0)

    def decide(self, tick: int, period: float, history: list, task) -> Optional[int]:
        """The robot to drive this tick, or None."""
        if self.active is not None:
            if tick - self.active["start"] < round(self.seconds / period):
                return self.active["robot"]
            self.active["end"] = tick
            self.used.append(self.active)
            self.active = None
        window = round(self.window / period)
        recently = self.used and tick - self.used[-1]["end"] < window
        if len(self.used) >= self.budget or len(history) <= window or recently:
            return None
        progress = self.progress(history[-window - 1 :], task)
        at_goal = np.zeros(len(progress), dtype=bool)
        now = history[-1]
        if now.goals is not None:
            at_goal = np.linalg.norm(now.pos - now.goals, axis=-1) < 0.05
        progress = np.where(at_goal, np.inf, progress)
        robot = int(np.argmin(progress))
        if progress[robot] < self.stuck_below:
            self.active = {"id": len(self.used), "robot": robot, "start": tick, "progress": float(progress[robot])}
            return robot
        return None

    @property
    def left(self) -> int:
        return self.budget - len(self.used) - (self.active is not None)


class StopSignal(threading.Event):
    """Set from another thread (the studio's page: Esc, a closed or hidden page) to stop a deployment; the
    robots get zeros and the log says why."""

    reason = ""

    def stop(self, reason: str) -> None:
        if not self.is_set():
            self.reason = reason
        self.set()


def deploy(controller, link, task, steps: int, supervisor=None, arena=None, realtime: bool = False,
           log: Optional[Path] = None, on_tick=None, stop: Optional[StopSignal] = None,
           record: Optional[dict] = None) -> dict:
    """Run ``controller`` (r2bc.robot.runtime) through ``link`` for ``steps`` control periods.

    ``supervisor``: a ``Supervisor`` (scripted) or anything with its ``decide``/``drive``/``active``/``used``/
    ``left`` (r2bc.robot.studio's person at the page). ``on_tick(tick, reading, row)`` is called after each
    tick's command is sent. ``stop`` ends the run early. ``record`` joins the log's metadata."""
    from r2bc.robot.profiles import ARENA, PROFILES

    arena = arena or ARENA
    profile = PROFILES[task.robot]
    period, mpu = task.dt, arena.metres_per_unit
    safety = SafetyFilter(profile, task.n_agents, period)
    observer = Observer(task)
    rows, history, reasons = [], [], []
    deadline = time.monotonic()
    ended = "the run's steps are done"
    try:
        for tick in range(steps):
            if stop is not None and stop.is_set():
                ended = f"stopped: {stop.reason}"
                break
            reading = link.read()
            history.append(reading)
            history = history[-200:]
            obs = observer(reading_to_units(reading, mpu)).numpy()
            policy = controller.act(obs)
            executed = policy.copy()
            robot = supervisor.decide(tick, period, history, task) if supervisor else None
            if robot is not None and supervisor.drive is not None:
                executed[robot] = supervisor.drive(obs)[robot]
            metric = executed.astype(np.float64).copy()
            metric[:, 0] *= mpu  # VMAS units/s -> m/s (angular velocities are rad/s either way)
            command = safety.filter(metric, reading.ages)
            link.send(command)
            if safety.reasons:
                reasons.append({"tick": tick, "reasons": list(safety.reasons)})
            rows.append({"tick": tick, "time": tick * period, "pos": reading.pos.copy(), "rot": reading.rot.copy(),
                         "obs": obs, "policy": policy, "executed": executed, "command": command,
                         "supervised": robot, "intervention": supervisor.active["id"] if robot is not None else None,
                         "budget_left": supervisor.left if supervisor else 0, "reading": reading})
            if on_tick is not None:
                on_tick(tick, reading, rows[-1])
            if hasattr(link, "advance"):
                link.advance()
            if realtime:
                deadline += period
                time.sleep(max(0.0, deadline - time.monotonic()))
    except LinkLost as exc:
        ended = f"the link was lost ({exc})"
        raise
    except KeyboardInterrupt:
        ended = "interrupted (Ctrl-C)"
        raise
    except BaseException as exc:
        ended = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        zeros = safety.stop()
        if hasattr(link, "stop_robots"):
            link.stop_robots()
        else:
            link.send(zeros)
        if supervisor is not None and supervisor.active is not None:
            supervisor.active["end"] = len(rows)
            supervisor.used.append(supervisor.active)
            supervisor.active = None
        if log is not None and rows:
            write_log(Path(log), rows, task, {**(record or {}), "ended": ended, "filter": reasons[-50:],
                                              "returns": getattr(link, "returns", None),
                                              "interventions": supervisor.used if supervisor else []})
    return {"ticks": len(rows), "interventions": supervisor.used if supervisor else [], "ended": ended,
            "returns": getattr(link, "returns", None)}


DEPLOYMENT_FORMAT = "r2bc-deployment/1"


def next_log(folder: Path) -> Path:
    """``folder/deployment_NNNNN.parquet``: the next free name (a deployment never overwrites another)."""
    folder = Path(folder)
    taken = [int(p.stem.split("_")[1]) for p in folder.glob("deployment_*.parquet") if p.stem.split("_")[1].isdigit()]
    return folder / f"deployment_{max(taken, default=-1) + 1:05d}.parquet"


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


def write_log(path: Path, rows: list, task, record: dict) -> None:
    """Every tick of every robot, in the demonstrations' Parquet columns plus time, pose and command."""
    import pyarrow as pa

    from r2bc.studio.storage import COLUMNS, SOURCES, write_table

    N, T = task.n_agents, len(rows)
    stack = lambda key: np.stack([r[key] for r in rows]).astype(np.float32)  # [T, N, ...]
    supervised = np.array([[r["supervised"] == i for i in range(N)] for r in rows])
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
        "time": pa.array(np.repeat(np.array([r["time"] for r in rows], dtype=np.float32), N)),
        "pose": vec(np.concatenate([stack("pos"), stack("rot")[..., None]], -1)),
        "command": vec(stack("command")),
        "intervention": pa.array(np.repeat(np.array([-1 if r["intervention"] is None else r["intervention"]
                                                     for r in rows], dtype=np.int16), N)),
        "budget_left": pa.array(np.repeat(np.array([r["budget_left"] for r in rows], dtype=np.int16), N)),
    })
    first = rows[0]["reading"]
    if first.goals is not None:  # what the replay draws besides the robots: each robot's goal, or the box and its goal
        table = table.append_column("goal", vec(np.stack([r["reading"].goals for r in rows]).astype(np.float32)))
    if first.box_pos is not None:
        box = np.stack([np.r_[r["reading"].box_pos, r["reading"].box_rot, r["reading"].goal] for r in rows])
        table = table.append_column("box", vec(np.repeat(box.astype(np.float32), N, axis=0)))
    assert list(table.column_names)[: len(COLUMNS)] == list(COLUMNS)
    meta = {"format": DEPLOYMENT_FORMAT, "r2bc_version": __version__, "task": task.name, "kind": "deployment",
            "steps": T, "units": {"pose": "m, m, rad", "command": "m/s, rad/s", "goal": "m",
                                  "box": "x m, y m, rotation rad, goal x m, goal y m",
                                  "action": list(task.action_units)}, **record}
    write_table(path, table.replace_schema_metadata({"r2bc": json.dumps(meta, default=float)}))


def _link_factory(args, task):
    """seed -> a link: a fresh simulated arena per run (``--seed`` + run), or the one rosbridge connection."""
    from r2bc.robot.links import Perturbations, RosbridgeLink, SimLink
    from r2bc.robot.profiles import load_profile

    if args.link == "sim":
        perturb = lambda seed: Perturbations(args.actuation_noise, args.actuation_lag, args.tracking_noise,
                                             args.dropped_frames, args.box_drag, seed)
        return lambda seed: SimLink(task, seed, perturb(seed))
    profile = load_profile(args.profile or task.robot)
    goals = np.array(args.goals, dtype=float).reshape(-1, 2) if args.goals else None
    link = RosbridgeLink(args.url, args.robot_ids, profile, goals=goals if task.name == "robot_navigation" else None,
                         box_topic=args.box_topic,
                         box_goal=goals[0] if goals is not None and task.name == "block_pushing" else None)
    return lambda seed: link


def run_deploy(args) -> None:
    from r2bc.robot.runtime import load
    from r2bc.tasks import get_task

    controller = load(args.folder)
    task = get_task(controller.contract["task"])
    if task.robot is None:
        raise ValueError(f"{args.folder} holds {task.name} policies; deployment is for the robot tasks")
    steps = args.steps or task.horizon
    if args.interventions is None:
        args.interventions = 2 if args.studio else 0
    if args.interventions < 0 or args.intervention_seconds <= 0:
        raise ValueError("--interventions must be >= 0 and --intervention-seconds > 0")
    make_link = _link_factory(args, task)
    if args.studio:
        _deploy_in_studio(args, controller, task, steps, make_link)
        return
    drive = None
    if args.interventions:
        from r2bc.experts import load_expert
        from r2bc.tasks import observation_size

        import torch

        expert = load_expert(task, args.expert, obs_dim=observation_size(task))
        drive = lambda obs: expert(torch.tensor(obs)).numpy()
    supervisor = Supervisor(args.interventions, args.intervention_seconds, drive) if args.interventions else None
    link = make_link(args.seed)
    log = Path(args.log) if args.log else next_log(Path(args.folder) / "deployments")
    record = {"seed": args.seed, "link": args.link, "supervisor": "scripted (the expert)" if supervisor else None,
              "budget": {"interventions": args.interventions, "seconds": args.intervention_seconds}}
    try:
        result = deploy(controller, link, task, steps, supervisor, realtime=args.link != "sim" or args.realtime,
                        log=log, record=record)
    except LinkLost as exc:
        raise ValueError(f"the link to the robots was lost ({exc}); zeros were sent to every robot that could "
                         f"still be reached; the log is {log}") from None
    finally:
        link.close()
    print(f"deployed {task.name} for {result['ticks']} ticks ({result['ended']}); "
          f"{len(result['interventions'])} interventions"
          + (f"; cumulative reward {result['returns']:.3f}" if result["returns"] is not None else "") + f"; log {log}")


def _deploy_in_studio(args, controller, task, steps: int, make_link) -> None:
    import asyncio
    import logging
    import sys

    from r2bc.robot.studio import DeploymentStudio, serve_deployment

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
    studio = DeploymentStudio(controller, task, make_link, Path(args.folder), steps, args.interventions,
                              args.intervention_seconds, seed=args.seed, link_name=args.link, runs=args.runs)
    try:
        asyncio.run(serve_deployment(studio, host=args.host, port=args.port, open_browser=args.open))
    except KeyboardInterrupt:
        print(f"\nr2bc deploy: stopped (Ctrl-C); every robot was sent zeros; logs in {studio.logs}", file=sys.stderr)
    finally:
        if args.link != "sim":
            make_link(0).close()
