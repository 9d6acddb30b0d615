"""``r2bc deploy``: exported policies on robots (or the simulated arena) at the control rate, with a supervisor.

Each tick: read the poses from the link, build every robot's observation with r2bc.tasks.robots.observe (the
function the simulator used in training), act with the numpy runtime, let the supervisor take over a robot
within its budget (the paper: 0, 1 or 2 takeovers of 3 s, of a robot that looks stuck, the others on their
policies; r2bc.takeovers), pass the commands through the safety filter, send them, and log the tick. Whatever
ends the run — its end, an exception, a lost link, Ctrl-C, SIGTERM, a stop from the studio's page — the robots
are sent zeros.

The supervisor is scripted (``Supervisor``: the most stuck robot, driven by the expert) or the person at the
studio's page (``r2bc deploy --studio``, r2bc.robot.page). The log (``DIR/deployments/deployment_NNNNN.parquet``,
r2bc.storage.deployments) uses the demonstrations' columns plus time, pose, goals or box and the filtered
command, so a deployment can be read like a session, replayed from its poses, and its takeovers used as
demonstrations (kept = the supervisor's steps; ``r2bc teach --import-deployment``).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from r2bc.processes import signals_deferred, stop_reason
from r2bc.robot.links import LinkLost
from r2bc.robot.safety import SafetyFilter
from r2bc.storage.deployments import Tick, write_log
from r2bc.takeovers import TakeoverBudget, Takeovers
from r2bc.tasks.robots.observe import Observer, reading_to_units
from r2bc.tasks.robots.profiles import ARENA, PROFILES, Arena


@dataclass
class Supervisor:
    """A scripted supervisor: when a robot looks stuck — the least progress over the last ``window`` seconds,
    below ``stuck_below`` metres — it takes that robot over for the budget's seconds, up to its count, driving
    it with ``drive`` (obs [N, O] -> actions [N, A]: e.g. the expert). It holds a takeover to its end, and
    waits a window after one before the next."""

    budget: TakeoverBudget
    drive: Optional[Callable] = None
    window: float = 3.0
    stuck_below: float = 0.03
    near_box: float = 0.25
    """Block pushing: a robot this close to the box's centre (m; the box is 0.30 m long) shares its progress."""
    takeovers: Optional[Takeovers] = None

    def progress(self, history: list) -> np.ndarray:
        """Metres of useful progress per robot over the window. Navigation: toward its own goal. Block pushing:
        toward the box, plus the box's progress toward its goal for the robots at the box (pushing it), so a
        robot spinning in place or driving off is stuck however far it drives."""
        then, now = history[0], history[-1]
        if now.goals is not None:
            return np.linalg.norm(then.pos - then.goals, axis=-1) - np.linalg.norm(now.pos - now.goals, axis=-1)
        to_box = lambda r: np.linalg.norm(r.pos - r.box_pos, axis=-1)
        box = np.linalg.norm(then.box_pos - then.goal) - np.linalg.norm(now.box_pos - now.goal)
        return to_box(then) - to_box(now) + np.where(to_box(now) < self.near_box, box, 0.0)

    def _stuck(self, tick: int, period: float, history: list) -> tuple[Optional[int], Optional[float]]:
        """The robot that looks stuck now (and its progress), or None."""
        window = round(self.window / period)
        used = self.takeovers.used
        if (used and tick - used[-1].end_step < window) or len(history) <= window or self.takeovers.left <= 0:
            return None, None
        progress = self.progress(history[-window - 1 :])
        now = history[-1]
        if now.goals is not None:  # a robot at its goal is not stuck
            progress = np.where(np.linalg.norm(now.pos - now.goals, axis=-1) < 0.05, np.inf, progress)
        robot = int(np.argmin(progress))
        return (robot, float(progress[robot])) if progress[robot] < self.stuck_below else (None, None)

    def decide(self, tick: int, period: float, history: list) -> Optional[int]:
        """The robot to drive this tick, or None."""
        if self.takeovers is None:
            self.takeovers = Takeovers(self.budget, period)
        active = self.takeovers.active
        if active is not None:
            return self.takeovers.update(tick, active.robot)
        robot, progress = self._stuck(tick, period, history)
        return self.takeovers.update(tick, robot, by="scripted", progress=progress)


class StopSignal(threading.Event):
    """Set from another thread (the studio's page: Esc, a closed or hidden page) to stop a deployment; the
    robots get zeros and the log says why."""

    reason = ""

    def stop(self, reason: str) -> None:
        if not self.is_set():
            self.reason = reason
        self.set()


@dataclass
class Result:
    ticks: int
    takeovers: list = field(default_factory=list)
    """The takeovers' records (r2bc.takeovers.Takeover.to_json)."""
    ended: str = ""
    returns: Optional[float] = None
    """The simulated arena's cumulative team reward (the sim link); None on robots."""
    zeros_confirmed: bool = False
    """The final zeros reached the robots' side of the link (the sim, or a rosbridge server that confirmed)."""
    stale_ticks: int = 0
    """Ticks on which a stale pose (old, never seen, frozen tracker) stopped a robot."""
    log: Optional[Path] = None

    def stopped(self, profile) -> str:
        """What became of the robots, in words."""
        if self.zeros_confirmed:
            return "every robot was sent zeros and the link confirmed them"
        return (f"the zeros could not be confirmed: the robots stop by their firmware's {profile.command_timeout:g} s "
                f"command timeout, the only safety left")


def deploy(controller, link, task, steps: int, supervisor=None, arena=None, realtime: bool = False,
           log: Optional[Path] = None, on_tick=None, stop: Optional[StopSignal] = None,
           record: Optional[dict] = None, on_end: Optional[Callable] = None) -> Result:
    """Run ``controller`` (r2bc.robot.runtime) through ``link`` for ``steps`` control periods.

    ``supervisor``: a ``Supervisor`` (scripted) or the person at the page (r2bc.robot.page.PageSupervisor):
    anything with ``decide(tick, period, history)``, ``drive(obs)`` and ``takeovers``. ``on_tick(tick)`` is
    called with each tick's ``Tick`` after its command is sent. ``stop`` ends the run early. ``record`` joins
    the log's metadata. ``on_end(result)`` is called once the robots were sent zeros and the log written,
    however the run ended (then an exception, if one ended it, goes on). The arena and the control period are
    the contract's (r2bc.robot.commands.check_deployable has checked them against the task)."""
    contract = getattr(controller, "contract", {}) or {}
    arena = arena or (Arena(**contract["arena"]) if contract.get("arena") else ARENA)
    profile = PROFILES[task.robot]
    period, mpu = contract.get("control_period_s", task.dt), arena.metres_per_unit
    safety = SafetyFilter(profile, task.n_agents, period)
    observer = Observer(task)
    ticks, history, reasons = [], [], []
    deadline = time.monotonic()
    ended = "the run's steps are done"
    result = Result(0)
    try:
        for tick in range(steps):
            if stop is not None and stop.is_set():
                ended = f"stopped: {stop.reason}"
                break
            reading = link.read()
            history = (history + [reading])[-200:]
            obs = observer(reading_to_units(reading, mpu)).numpy()
            robot = supervisor.decide(tick, period, history) if supervisor else None
            if np.isfinite(obs).all():
                policy = controller.act(obs)
                executed = policy.copy()
                if robot is not None and supervisor.drive is not None:
                    executed[robot] = supervisor.drive(obs)[robot]
            else:  # a pose the estimator let through but the observation cannot hold: no one acts on it
                policy = executed = np.full((task.n_agents, len(task.action_units)), np.nan, dtype=np.float32)
            metric = executed.astype(np.float64).copy()
            metric[:, 0] *= mpu  # VMAS units/s -> m/s (angular velocities are rad/s either way)
            command = safety.filter(metric, reading.ages, reading.frozen, reading.implausible)
            link.send(command)
            if safety.reasons:
                reasons.append({"tick": tick, "reasons": list(safety.reasons)})
            takeovers = supervisor.takeovers if supervisor else None
            ticks.append(Tick(tick=tick, time=tick * period, reading=reading, obs=obs, policy=policy,
                              executed=executed, command=command, supervised=robot,
                              takeover=takeovers.active.id if robot is not None else None,
                              budget_left=takeovers.left if takeovers else 0,
                              stale=safety.stale(reading.ages, reading.frozen, reading.implausible)))
            if on_tick is not None:
                on_tick(ticks[-1])
            if hasattr(link, "advance"):
                link.advance()
            if realtime:
                deadline += period
                time.sleep(max(0.0, deadline - time.monotonic()))
    except LinkLost as exc:
        ended = f"the link was lost ({exc})"
        raise
    except KeyboardInterrupt as exc:
        ended = f"interrupted ({stop_reason(exc) or exc or 'Ctrl-C'})"
        raise
    except BaseException as exc:
        ended = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        with signals_deferred():  # a second Ctrl-C or SIGTERM must not cut the zeros or the log short
            confirmed = _stop(link, safety)
            takeovers = supervisor.takeovers if supervisor is not None and supervisor.takeovers else None
            if takeovers is not None:
                takeovers.end(len(ticks), "the deployment ended")
            used = takeovers.records() if takeovers else []
            health = link.health() if hasattr(link, "health") else {}
            result = Result(len(ticks), used, ended, getattr(link, "returns", None), confirmed, safety.stopped_ticks,
                            Path(log) if log is not None else None)
            if log is not None:
                write_log(Path(log), ticks, task, {
                    **(record or {}), "ended": ended, "zeros_confirmed": confirmed, "filter": reasons[-50:],
                    "stale_ticks": safety.stopped_ticks, "link": health,
                    "returns": getattr(link, "returns", None), "interventions": used})
            if on_end is not None:
                on_end(result)
    return result


def _stop(link, safety: SafetyFilter) -> bool:
    """Zeros to every robot; whether the link confirmed them."""
    zeros = safety.stop()
    try:
        if hasattr(link, "stop_robots"):
            return bool(link.stop_robots())
        link.send(zeros)
        return True
    except Exception:
        return False


PHYSICAL = ("footprint_radius", "wheel_separation", "wheel_radius", "max_linear", "max_angular", "max_linear_accel",
            "max_angular_accel", "firmware_max_linear", "firmware_max_angular", "command_timeout")


def check_deployable(contract: dict, task, profile) -> Arena:
    """The contract (r2bc.robot.runtime.read_contract) against the task it names and the robots' profile: the
    arena to convert units with, or a ValueError with one line."""
    from r2bc.tasks import observation_size

    where = "contract.json"
    if task.robot is None:
        raise ValueError(f"{where} holds {task.name} policies; deployment is for the robot tasks")
    if contract["n_robots"] != task.n_agents or contract["observation"]["size"] != observation_size(task) \
            or contract["action"]["size"] != len(task.action_units):
        raise ValueError(f"{where}: {contract['n_robots']} robots, observation {contract['observation']['size']}, "
                         f"action {contract['action']['size']} do not fit {task.name} ({task.n_agents} robots, "
                         f"{observation_size(task)}, {len(task.action_units)})")
    if abs(contract["control_period_s"] - task.dt) > 1e-9:
        raise ValueError(f"{where}: control_period_s {contract['control_period_s']} s, but {task.name}'s policies "
                         f"act every {task.dt} s (they were trained so)")
    try:
        arena = Arena(**contract["arena"]) if contract.get("arena") else ARENA
    except TypeError:
        raise ValueError(f"{where}: arena {contract.get('arena')!r} is not an arena") from None
    if arena != ARENA:
        raise ValueError(f"{where}: the arena {contract['arena']} is not the one {task.name} was simulated in "
                         f"({ARENA.width} x {ARENA.height} m, {ARENA.metres_per_unit} m per unit)")
    shipped = contract.get("robot") or {}
    differ = [k for k in PHYSICAL if k in shipped and abs(float(shipped[k]) - getattr(profile, k)) > 1e-9]
    if differ:
        raise ValueError(f"{where}: the policies were exported for robots with other "
                         f"{', '.join(f'{k} ({shipped[k]} vs {getattr(profile, k)})' for k in differ)} than the "
                         f"profile {profile.name!r}")
    high = np.maximum(np.abs(contract["action"]["low"]), np.abs(contract["action"]["high"]))
    linear, angular = high[0] * arena.metres_per_unit, high[1]
    if linear > profile.firmware_max_linear + 1e-9 or angular > profile.firmware_max_angular + 1e-9:
        raise ValueError(f"{where}: action bounds {linear:.3g} m/s, {angular:.3g} rad/s are beyond the robots' "
                         f"firmware limits ({profile.firmware_max_linear} m/s, {profile.firmware_max_angular} rad/s)")
    return arena
