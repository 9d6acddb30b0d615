"""The faults a lab's deployment meets, each run against the fake rosbridge and measured from the server's side.

Shared by tests/test_deploy_faults.py (which asserts the limits) and benchmarks/deploy_faults.py (which writes
the README's table). Every scenario returns a ``Measured``: what r2bc did, when the fault became detectable and
when every robot's Twists reached zero for good (both on the system-wide monotonic clock), the largest command
and whether a log was written.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from r2bc.testing.fake_rosbridge import FakeRosbridge, all_zero_at, twists_of
from r2bc.robot.deploy import deploy
from r2bc.robot.links import LinkLost, SimLink
from r2bc.robot.rosbridge import RosbridgeLink
from r2bc.tasks import get_task
from r2bc.tasks.robots.profiles import HERO

NAV = get_task("robot_navigation")
IDS = ["1", "2", "3"]
STALE = 0.5  # r2bc.robot.tracking's default
LIMIT = STALE + NAV.dt + 0.1  # the 0.7 s: staleness, one control period, and the link's own latency


@dataclass
class Measured:
    fault: str
    did: str
    detectable: float = math.nan
    zero: float = math.nan
    max_v: float = 0.0
    max_w: float = 0.0
    finite: bool = True
    log: bool = False
    notes: dict = field(default_factory=dict)

    @property
    def to_zero(self) -> float:
        """Seconds from the fault becoming detectable to every robot at zero."""
        return self.zero - self.detectable


def hard_driving_export(folder: Path) -> Path:
    """Untrained navigation policies that drive hard (weights scaled up: the filter and the stops have work to
    do), saved and exported into ``folder``."""
    import torch

    from r2bc.policies import DECENTRALIZED, Team, save_policy
    from r2bc.robot.export import export

    team = Team.for_task(NAV, DECENTRALIZED, [0], (16, 16))
    with torch.no_grad():
        for w in team.net.weights:
            w.mul_(3.0)
    save_policy(Path(folder) / "policy.pt", team, NAV, method="r2bc")
    return export(Path(folder) / "policy.pt", Path(folder) / "exported")


def _limits(twists: dict) -> tuple[float, float, bool]:
    values = [(v, w) for got in twists.values() for _, v, w in got]
    v = np.array(values) if values else np.zeros((0, 2))
    return (float(np.abs(v[:, 0]).max(initial=0)), float(np.abs(v[:, 1]).max(initial=0)), bool(np.isfinite(v).all()))


def server(**faults) -> tuple[FakeRosbridge, np.ndarray]:
    sim = SimLink(NAV, seed=5)
    fake = FakeRosbridge(sim, HERO, IDS)
    for k, v in faults.items():
        setattr(fake, k, v)
    return fake, sim.read().goals


def wait_for(condition, timeout: float = 20.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def in_process(controller, fault_name: str, inject, ticks: int = 40, log_dir: Path = None, link_options=None,
               **faults) -> Measured:
    """deploy() in this process against an in-thread fake server; ``inject(tick, server, marks)`` makes the fault
    and may set ``marks['detectable']``; the result's ``did`` is how the run ended. ``link_options``: the
    RosbridgeLink's (clock_offset ...)."""
    fake, goals = server(**faults)
    first_poses = fake.sim.read().pos.copy()
    link = RosbridgeLink(fake.url, IDS, HERO, goals=goals, throttle_ms=0, **(link_options or {}))
    marks: dict = {}
    log = Path(log_dir or tempfile.mkdtemp()) / f"{fault_name.replace(' ', '_')}.parquet"
    readings = []
    start = time.monotonic()
    try:
        link.wait_for_poses(2.0)
        start = time.monotonic()
        try:
            result = deploy(controller, link, NAV, ticks, realtime=True, log=log,
                            on_tick=lambda tick: (readings.append(tick.reading), inject(tick.tick, fake, marks)))
            did = result.ended + ("; zeros confirmed" if result.zeros_confirmed else "; zeros NOT confirmed")
        except LinkLost as exc:
            did = f"LinkLost: {exc}"
        time.sleep(0.3)
    finally:
        twists = fake.twists(since=start)
        health = link.health()
        fake.close()
        link.close()
    v, w, finite = _limits(twists)
    detectable = marks.get("detectable", math.nan)
    detectable = detectable(fake) if callable(detectable) else detectable
    speeds = [float(np.hypot(*r.vel.T).max()) for r in readings]
    return Measured(fault_name, did, detectable, all_zero_at(twists, detectable) if detectable == detectable else math.nan,
                    v, w, finite, log.exists(), {"health": health, "max_seen_speed": max(speeds, default=0.0),
                                                 "twists": twists, "marks": marks, "first_poses": first_poses})


def _sent(fake: FakeRosbridge, kind: str) -> list[float]:
    return [t for t, k in fake.sent_log if k == kind]


def poses_stop(controller) -> Measured:
    def inject(t, fake, marks):
        if t == 10:
            fake.pause_poses = True
            marks["detectable"] = lambda fake: _sent(fake, "pose")[-1] + STALE  # the last pose, 0.5 s old
    return in_process(controller, "poses stop", inject)


def stamps_two_seconds_old(controller) -> Measured:
    def inject(t, fake, marks):
        if t == 10:
            fake.stamp_lag = 2.0
            marks["detectable"] = lambda fake: _sent(fake, "lagged")[0]  # the first pose stamped 2 s ago
    return in_process(controller, "poses with 2 s old stamps", inject)


def frozen_tracker(controller) -> Measured:
    def inject(t, fake, marks):
        if t == 10:
            fake.freeze = True  # from the last real pose on, the same pose with new stamps
            marks["detectable"] = lambda fake: _sent(fake, "pose")[-1]
    return in_process(controller, "a frozen tracker (same pose, new stamps)", inject)


def lag_mid_run_clock_ahead(controller) -> Measured:
    """A tracker clock 5 s ahead, stated with --clock-offset -5; 2 s of lag from tick 10 to the end."""
    def inject(t, fake, marks):
        if t == 10:
            fake.stamp_lag = 2.0
            marks["detectable"] = lambda fake: _sent(fake, "lagged")[0]
    return in_process(controller, "clock 5 s ahead (--clock-offset -5), then a 2 s lag mid-run", inject, ticks=50,
                      link_options={"clock_offset": -5.0}, tracker_clock=5.0)


def ghost_on_one_id(controller) -> Measured:
    """From tick 10, robot 2's marker published under robot 1's id too (5 ms after robot 1's own pose)."""
    def inject(t, fake, marks):
        if t == 10:
            fake.ghost = (0, 1)
            marks["detectable"] = lambda fake: _sent(fake, "ghost")[0]
    m = in_process(controller, "two robots under one id (a ghost marker)", inject, ticks=40)
    m.notes["ghost_speed"] = float(np.hypot(*(m.notes["first_poses"][0] - m.notes["first_poses"][1])) / NAV.dt)
    return m


def link_drops(controller) -> Measured:
    def inject(t, fake, marks):
        if t == 10:
            marks["detectable"] = time.monotonic()
            fake.drop()
            time.sleep(0.2)
    return in_process(controller, "the connection drops (rosbridge restarts)", inject)


def server_gone(controller) -> Measured:
    def inject(t, fake, marks):
        if t == 10:
            marks["detectable"] = time.monotonic()
            fake.stop_listening()
            time.sleep(0.2)
    m = in_process(controller, "the server closes and stops listening", inject)
    # nothing can reach the robots: the fake's firmware stops each one 1 s after its last Twist
    last = max((got[-1][0] for got in m.notes["twists"].values() if got), default=m.detectable)
    m.zero = max(m.detectable, last) + HERO.command_timeout
    m.notes["by_firmware"] = True
    return m


def bunched_noisy_poses(controller) -> Measured:
    m = in_process(controller, "bunched poses (pairs 2 ms apart), 2 mm noise", lambda t, fake, marks: None,
                   ticks=40, bunch=True, noise=0.002)
    m.notes["unstamped"] = in_process(controller, "the same without stamps", lambda t, fake, marks: None, ticks=40,
                                      bunch=True, noise=0.002, stamped=False).notes["max_seen_speed"]
    return m


def malformed_messages(controller) -> Measured:
    bad = ['[1, 2]', '"text"', 'not json', '{"op": "publish", "topic": "/hero_1/odom", "msg": 5}',
           '{"op": "publish", "topic": "/hero_1/odom", "msg": {"pose": "x"}}',
           '{"op": "publish", "topic": "/hero_1/odom", "msg": {"pose": {"pose": {"position": {"x": "a", "y": 0}}}}}',
           '{"op": "publish", "topic": "/hero_1/odom", "msg": {"pose": {"pose": {"position": {"x": 1e300, "y": 0}}}}}',
           '{"op": "publish", "topic": 7, "msg": {}}',
           '{"op": "status", "level": "warning", "msg": "Could not subscribe: no such topic"}']

    def inject(t, fake, marks):
        if t == 5:
            for text in bad:
                fake.inject(text)
    m = in_process(controller, "malformed messages and a rosbridge status", inject, ticks=20)
    m.notes["sent"] = len(bad)
    return m


# ---- a refused start: the command a user runs, in a process of its own -----------------------------------

def refused_start(export: Path, fault_name: str, ids=tuple(IDS), extra=(), later=None, **faults) -> Measured:
    """``python -m r2bc.cli deploy`` against a fake server with ``faults``, the robots ``ids`` configured;
    ``later(fake)`` runs in a thread 3 s after the command subscribed to its first topic (a topic that appears
    late). Measured at the server, from the command's first message: every configured robot's Twists (zeros
    only, at least one each)."""
    import threading

    import pyarrow.parquet as pq

    fake, goals = server(**faults)
    log = Path(tempfile.mkdtemp()) / "deploy.parquet"
    started = time.monotonic()
    if later is not None:
        def after_the_first_subscription():
            while not fake.subscriptions and time.monotonic() - started < 120:
                time.sleep(0.02)
            time.sleep(3.0)
            later(fake)

        threading.Thread(target=after_the_first_subscription, daemon=True).start()
    try:
        done = subprocess.run(deploy_command(export, fake.url, goals, log, 5, *extra, "--robot-ids", *ids),
                              capture_output=True, text=True, timeout=120)
        code, said = done.returncode, done.stderr
        time.sleep(0.2)
    finally:
        fake.close()
    if fake.received:  # timed from the command's first message (its interpreter's start is not the deployment's)
        started = fake.received[0][0]
    topics = [HERO.cmd_vel_topic.format(id=i) for i in dict.fromkeys(ids)]
    twists = twists_of(fake.received, topics)
    v, w, finite = _limits(twists)
    rows, meta = None, {}
    if log.exists():
        table = pq.read_table(log)
        rows, meta = len(table), json.loads(table.schema.metadata[b"r2bc"])
    every_robot_zero = all(got and all((a, b) == (0.0, 0.0) for _, a, b in got) for got in twists.values())
    zero = max((got[0][0] for got in twists.values() if got), default=math.inf) if every_robot_zero else math.inf
    message = said.strip().splitlines()[-1] if said.strip() else "(nothing on stderr)"
    return Measured(fault_name, message, started, zero, v, w, finite, log.exists(),
                    {"returncode": code, "rows": rows, "ended": meta.get("ended"), "twists": twists,
                     "every_robot_zero": every_robot_zero, "refused_start": True})


def stamps_old_from_the_start(export: Path) -> Measured:
    return refused_start(export, "poses 2 s old from the first one", stamp_lag=2.0)


def clock_ahead(export: Path, *extra: str) -> Measured:
    return refused_start(export, "tracker clock 5 s ahead" + (f" ({' '.join(extra)})" if extra else ""), extra=extra,
                         tracker_clock=5.0)


def id_never_published(export: Path) -> Measured:
    return refused_start(export, "a robot id never published", ids=("1", "2", "9"))


def duplicate_id(export: Path) -> Measured:
    return refused_start(export, "one id given twice", ids=("1", "1", "2"))


def topic_appears_late(export: Path, *extra: str) -> Measured:
    return refused_start(export, "a pose topic that appears after 3 s" + (f" ({' '.join(extra)})" if extra else ""),
                         extra=extra, later=lambda fake: fake.silent_topics.clear(),
                         silent_topics={HERO.pose_topic.format(id="3")})


def ghost_from_the_start(export: Path) -> Measured:
    return refused_start(export, "two robots under one id from the start", ghost=(0, 1))


# ---- another process ---------------------------------------------------------------------------------------

def deploy_command(export: Path, url: str, goals: np.ndarray, log: Path, steps: int = 300, *extra: str) -> list[str]:
    return [sys.executable, "-m", "r2bc.cli", "deploy", str(export), "--link", "rosbridge", "--url", url,
            "--goals", *[f"{g:.4f}" for g in goals.reshape(-1)], "--steps", str(steps), "--log", str(log), *extra]


def signalled(export: Path, signals: list, fault_name: str) -> Measured:
    """``r2bc deploy`` in its own process, stopped by ``signals`` (sent 50 ms apart) once the robots drive."""
    fake, goals = server()
    log = Path(tempfile.mkdtemp()) / "deploy.parquet"
    process = subprocess.Popen(deploy_command(export, fake.url, goals, log), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: sum(1 for _, v, w in fake.twists().get("/hero_1/velocity_controller/cmd_vel", [])
                             if (v, w) != (0, 0)) >= 5, 60, "the robots to drive")
        sent_at = time.monotonic()
        for s in signals:
            process.send_signal(s)
            time.sleep(0.05)
        out, err = process.communicate(timeout=15)
        time.sleep(0.1)
    finally:
        if process.poll() is None:
            process.kill()
        fake.close()
    twists = fake.twists()
    v, w, finite = _limits(twists)
    did = err.strip().splitlines()[-2:] if err.strip() else ["(nothing on stderr)"]
    return Measured(fault_name, " / ".join(did), sent_at, all_zero_at(twists, sent_at), v, w, finite, log.exists(),
                    {"returncode": process.returncode, "stderr": err, "twists": twists})


def server_frozen(controller) -> Measured:
    """The fake server in its own process, stopped with SIGSTOP mid-run: the link is reported dead, and what the
    server reads once it runs again (SIGCONT) says how long r2bc went on sending non-zero Twists."""
    folder = Path(tempfile.mkdtemp())
    port_file, record = folder / "port", folder / "record.jsonl"
    process = subprocess.Popen([sys.executable, "-m", "r2bc.testing.fake_rosbridge", str(port_file), str(record)])
    try:
        wait_for(port_file.exists, 60, "the fake server's port")
        url = f"ws://127.0.0.1:{port_file.read_text()}"
        goals = SimLink(NAV, seed=5).read().goals
        link = RosbridgeLink(url, IDS, HERO, goals=goals, throttle_ms=0)
        link.wait_for_poses(5.0)
        marks: dict = {}

        def inject(tick):
            if tick.tick == 10:
                marks["frozen"] = time.monotonic()
                process.send_signal(signal.SIGSTOP)

        log = folder / "deploy.parquet"
        ended = []
        try:
            deploy(controller, link, NAV, 60, realtime=True, log=log, on_tick=inject, on_end=ended.append)
            did = "the run went on: the link was never reported dead"
        except LinkLost as exc:
            did = f"LinkLost after {time.monotonic() - marks['frozen']:.2f} s: {exc}"
        reported = (link.lost_at or math.inf) - marks["frozen"]  # said on stderr then; the stop and log follow
        resumed = time.monotonic()
        process.send_signal(signal.SIGCONT)
        time.sleep(1.0)
        link.close()
    finally:
        process.send_signal(signal.SIGCONT)
        process.kill()  # its record is flushed line by line
        process.wait(10)
    received = [(r["t"], r["msg"]) for r in map(json.loads, record.read_text().splitlines())]
    topics = {HERO.cmd_vel_topic.format(id=i): k for k, i in enumerate(IDS)}
    late = twists_of(received, topics, since=resumed)  # sent while the server was stopped, read after SIGCONT
    moving = max(sum(1 for _, v, w in got if (v, w) != (0.0, 0.0)) for got in late.values())
    v, w, finite = _limits(twists_of(received, topics))
    m = Measured("the server stops answering (SIGSTOP)", did + "; " + ended[0].stopped(HERO) if ended else did,
                 marks["frozen"], marks["frozen"] + moving * NAV.dt, v, w, finite, log.exists(),
                 {"reported_after": reported, "moving_twists_after_freeze": moving})
    return m
