"""``r2bc export`` and ``r2bc deploy``: the options records of the robot path's commands and what they run."""

from __future__ import annotations

import asyncio
import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from r2bc.experts import load_expert
from r2bc.options import ServerOptions, group, option
from r2bc.processes import stop_reason
from r2bc.robot.deploy import Supervisor, check_deployable, deploy
from r2bc.robot.export import export
from r2bc.robot.links import LinkLost, Perturbations, SimLink
from r2bc.robot.runtime import CONTRACT, load
from r2bc.storage.deployments import next_log, write_log
from r2bc.takeovers import TakeoverBudget
from r2bc.tasks import get_task, observation_size
from r2bc.tasks.robots.profiles import ARENA, load_profile


@dataclass(frozen=True)
class ExportOptions:
    """a run's or a session's policies as plain arrays for robots (numpy runtime)"""

    source: str = option(None, "a run folder's method folder (runs/x/r2bc), a session folder or a policy.pt",
                         positional=True)
    out: str = option(None, "folder to write (robot_<i>.npz or joint.npz, contract.json)", required=True)
    seed_index: int = option(0, "which training seed of a multi-seed run")
    onnx: bool = option(False, "also write ONNX files (the onnx extra)")


def run_export(options: ExportOptions) -> None:
    out = export(Path(options.source), Path(options.out), seed_index=options.seed_index, onnx=options.onnx)
    contract = json.loads((out / CONTRACT).read_text())
    print(f"exported {contract['kind']} {contract['method']} policies of {contract['task']} to {out}: "
          f"{', '.join(contract['files'] + contract.get('onnx', []))}")


@dataclass(frozen=True)
class PageOptions(ServerOptions):
    """the studio's page (--studio): watch the arena live, take over a robot"""

    studio: bool = option(False, "serve the page; the person at it is the supervisor (RB / Shift held: take over)")
    runs: Optional[int] = option(None, "stop after this many deployments (default: Ctrl-C)")
    open: bool = option(False, "open the page in the default browser")


@dataclass(frozen=True)
class SimOptions:
    """sim-to-real perturbations (--link sim)"""

    actuation_noise: float = option(Perturbations.actuation_noise, "relative std of executed velocities")
    actuation_lag: int = option(Perturbations.actuation_lag, "control periods of command lag")
    tracking_noise: float = option(Perturbations.tracking_noise, "std of tracked positions (m)")
    dropped_frames: float = option(Perturbations.dropped_frames, "probability a pose is lost")
    bunched_frames: float = option(Perturbations.bunched_frames, "probability a pose arrives a period late, "
                                                                 "together with the next")
    box_drag: Optional[float] = option(None, "the box's drag (VMAS default 0.25)")

    def perturbations(self, seed: int) -> Perturbations:
        return Perturbations(self.actuation_noise, self.actuation_lag, self.tracking_noise, self.dropped_frames,
                             self.bunched_frames, self.box_drag, seed)


@dataclass(frozen=True)
class RosbridgeOptions:
    """rosbridge (--link rosbridge)"""

    url: str = option("ws://localhost:9090", "the rosbridge server")
    robot_ids: tuple[str, ...] = option(("1", "2", "3"), "ids in the profile's topic names", many=True)
    profile: Optional[str] = option(None, "robot profile: hero or a JSON file")
    goals: Optional[tuple[float, ...]] = option(None, "goal positions in metres: x1 y1 x2 y2 ... (navigation), or "
                                                      "the box's goal x y", many=True, metavar="FLOAT")
    box_topic: Optional[str] = option(None, "block pushing: the box's pose topic")
    clock_offset: float = option(0.0, "our clock minus the tracker's, in seconds (0: the clocks are synchronised, "
                                      "e.g. by chrony); checked against the stamps at start, beyond the profile's "
                                      "clock_tolerance refused")
    pose_timeout: float = option(2.0, "seconds to wait at start for a pose on every topic")

    def check(self, task, n_robots: int):
        """(goals, box goal) in metres, or a one-line ValueError: before anything connects or moves."""
        from r2bc.robot.rosbridge import check_url

        check_url(self.url)
        if not self.pose_timeout > 0:
            raise ValueError(f"--pose-timeout must be positive, got {self.pose_timeout:g}")
        if len(self.robot_ids) != n_robots or len(set(self.robot_ids)) != len(self.robot_ids):
            raise ValueError(f"--robot-ids: the policies drive {n_robots} robots; give {n_robots} different ids "
                             f"(got {len(self.robot_ids)}: {' '.join(self.robot_ids) or 'none'})")
        want = 2 * n_robots if task.name == "robot_navigation" else 2
        what = f"x y for each of the {n_robots} robots" if want > 2 else "the box's goal x y"
        if not self.goals or len(self.goals) != want:
            raise ValueError(f"--goals: {task.name} needs {want} values ({what}, in metres), got "
                             f"{len(self.goals or ())}")
        goals = np.array(self.goals, dtype=float).reshape(-1, 2)
        half = np.array([ARENA.width, ARENA.height]) / 2
        if not (np.isfinite(goals).all() and (np.abs(goals) <= half).all()):
            raise ValueError(f"--goals must lie in the arena (|x| <= {half[0]} m, |y| <= {half[1]} m), got "
                             f"{' '.join(f'{g:g}' for g in self.goals)}")
        if task.name == "block_pushing" and not self.box_topic:
            raise ValueError("--box-topic: block pushing needs the box's pose topic")
        return (goals, None) if task.name == "robot_navigation" else (None, goals[0])


@dataclass(frozen=True)
class DeployOptions:
    """run exported policies on robots (rosbridge) or the simulated arena"""

    folder: str = option(None, "a folder r2bc export wrote", positional=True)
    link: str = option("sim", "sim (VMAS stands in for the arena) or rosbridge (the robots)",
                       choices=("sim", "rosbridge"))
    steps: Optional[int] = option(None, "control periods (default: the task's horizon)")
    interventions: Optional[int] = option(None, "takeovers the supervisor may make (the paper: 0, 1 or 2; "
                                                "default 0, or 2 with --studio)")
    intervention_seconds: float = option(TakeoverBudget.seconds, "... each at most this long")
    expert: Optional[str] = option(None, "without --studio the scripted supervisor drives with this expert "
                                         "(default: shipped)")
    log: Optional[str] = option(None, "Parquet log (default FOLDER/deployments/deployment_NNNNN.parquet, the "
                                      "next free)")
    seed: int = option(0, "sim: the initial configuration (--studio: of run 1)")
    page: PageOptions = group(PageOptions)
    realtime: bool = option(False, "sim: keep to the control period in wall time")
    sim: SimOptions = group(SimOptions)
    rosbridge: RosbridgeOptions = group(RosbridgeOptions)

    def budget(self) -> TakeoverBudget:
        count = self.interventions if self.interventions is not None else (
            TakeoverBudget.count if self.page.studio else 0)
        if count < 0 or not self.intervention_seconds > 0:
            raise ValueError("--interventions must be >= 0 and --intervention-seconds > 0")
        return TakeoverBudget(count, self.intervention_seconds)


def _link_factory(options: DeployOptions, task, profile, n_robots: int):
    """seed -> a link: a fresh simulated arena per run (``--seed`` + run), or the one rosbridge connection
    (checked, connected and delivering every pose, on a clock that agrees with ours, before anything moves)."""
    if options.link == "sim":
        return lambda seed: SimLink(task, seed, options.sim.perturbations(seed))
    from r2bc.robot.rosbridge import RosbridgeLink

    ros = options.rosbridge
    goals, box_goal = ros.check(task, n_robots)
    link = RosbridgeLink(ros.url, list(ros.robot_ids), profile, goals=goals, box_topic=ros.box_topic,
                         box_goal=box_goal, clock_offset=ros.clock_offset)
    try:
        link.wait_for_poses(ros.pose_timeout)
    except BaseException:
        link.close()  # the caller sends the zeros and writes the log (_refuse_start)
        raise
    print(f"r2bc deploy: every pose topic delivers; {link.clock_note()}", flush=True)
    return lambda seed: link


def _refuse_start(options: DeployOptions, task, profile, log: Path, why: str) -> str:
    """A start refused: zeros to every configured robot (over a connection of its own: the link may never have
    been made) and a log of no ticks that says why. Returns what became of the robots, in words."""
    confirmed = True
    if options.link == "rosbridge":
        from r2bc.robot.rosbridge import send_zeros

        confirmed = send_zeros(options.rosbridge.url, profile, list(dict.fromkeys(options.rosbridge.robot_ids)))
    write_log(log, [], task, {"seed": options.seed, "link": options.link, "ended": f"refused to start: {why}",
                              "zeros_confirmed": confirmed})
    return ("every robot was sent zeros and the link confirmed them" if confirmed else
            "the zeros could not be sent or confirmed")


def run_deploy(options: DeployOptions) -> None:
    controller = load(options.folder)
    task = get_task(controller.contract["task"])
    profile = load_profile(options.rosbridge.profile or task.robot) if task.robot else None
    check_deployable(controller.contract, task, profile)
    if options.steps is not None and options.steps <= 0:
        raise ValueError("--steps must be positive")
    steps = options.steps or task.horizon
    budget = options.budget()
    drive = None
    if budget.count and not options.page.studio:
        expert = load_expert(task, options.expert, obs_dim=observation_size(task))
        drive = lambda obs: expert(torch.tensor(obs)).numpy()
    log = Path(options.log) if options.log else next_log(Path(options.folder) / "deployments")
    try:
        make_link = _link_factory(options, task, profile, controller.n_robots)
    except ValueError as exc:  # LinkError too: the robots were never driven, but they get zeros and a log
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"{why}; {_refuse_start(options, task, profile, log, why)}; log {log}") from None
    if options.page.studio:
        _deploy_in_studio(options, controller, task, steps, budget, make_link)
        return
    supervisor = Supervisor(budget, drive) if budget.count else None
    link = make_link(options.seed)
    record = {"seed": options.seed, "link": options.link,
              "supervisor": "scripted (the expert)" if supervisor else None,
              "budget": {"interventions": budget.count, "seconds": budget.seconds}}
    ended: list = []
    try:
        result = deploy(controller, link, task, steps, supervisor,
                        realtime=options.link != "sim" or options.realtime, log=log, record=record,
                        on_end=ended.append)
    except LinkLost as exc:
        raise ValueError(f"the link to the robots was lost ({exc}); {ended[0].stopped(profile)}; "
                         f"the log is {log}") from None
    except KeyboardInterrupt:
        if ended:
            print(f"\nr2bc deploy: stopped after {ended[0].ticks} ticks; {ended[0].stopped(profile)}; log {log}",
                  file=sys.stderr, flush=True)
        raise
    except Exception as exc:
        if ended:
            print(f"r2bc deploy: {type(exc).__name__} after {ended[0].ticks} ticks; {ended[0].stopped(profile)}; "
                  f"log {log}", file=sys.stderr, flush=True)
        raise
    finally:
        link.close()
    stale = f"; stale poses stopped the robots on {result.stale_ticks} ticks" if result.stale_ticks else ""
    print(f"deployed {task.name} for {result.ticks} ticks ({result.ended}); {len(result.takeovers)} interventions"
          + (f"; cumulative reward {result.returns:.3f}" if result.returns is not None else "") + stale
          + f"; {result.stopped(profile)}; log {log}")


def _deploy_in_studio(options: DeployOptions, controller, task, steps: int, budget: TakeoverBudget,
                      make_link) -> None:
    from r2bc.robot.page import DeploymentStudio, serve_deployment  # the studio extra: FastAPI and uvicorn

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
    studio = DeploymentStudio(controller, task, make_link, Path(options.folder), steps, budget, seed=options.seed,
                              link_name=options.link, runs=options.page.runs)
    try:
        asyncio.run(serve_deployment(studio, options.page))
    except KeyboardInterrupt as stop:  # Ctrl-C, or SIGTERM / SIGHUP (r2bc.cli)
        why = f" ({stop_reason(stop) or 'Ctrl-C'})"
        print(f"\nr2bc deploy: stopped{why}; every robot was sent zeros; logs in {studio.logs}", file=sys.stderr)
    finally:
        if options.link != "sim":
            make_link(0).close()
