"""No process outlives the command that started it: ``r2bc teach`` ended by kill -9, SIGTERM or SIGHUP, or by an
exception in its loop, and ``r2bc deploy --studio`` ended by SIGTERM, leave nothing running 5 s later."""

import asyncio
import os
import re
import signal
import subprocess
import sys
import time

import pytest
from r2bc.testing.extras import needs
from r2bc.testing.process_table import descendants, processes, wait_gone

needs("fastapi")

from r2bc.demonstrators import DemonstratorSpec  # noqa: E402
from r2bc.options import ServerOptions  # noqa: E402
from r2bc.session import Session, SessionConfig  # noqa: E402
from r2bc.studio.commands import serve  # noqa: E402
from r2bc.studio.timing import StudioOptions  # noqa: E402

pytestmark = pytest.mark.slow


def _start(*args: str) -> tuple[subprocess.Popen, list[str]]:
    """Start ``r2bc <args>`` and read what it prints until its URL: (process, lines)."""
    proc = subprocess.Popen([sys.executable, "-m", "r2bc.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines = []
    while not any(re.search(r"open http://", line) for line in lines):
        line = proc.stdout.readline()
        assert line, f"r2bc {args[0]} exited before printing its URL: {lines}"
        lines.append(line)
    return proc, lines


def _teach(folder):
    return _start("teach", "--session", str(folder), "--port", "0", "--demonstrator", "expert", "--speed", "5",
                  "--countdown", "0", "--hidden", "16", "16")


@pytest.mark.parametrize("stop", [signal.SIGKILL, signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_teach_leaves_no_process_behind(tmp_path, stop):
    proc, _ = _teach(tmp_path / "session")
    deadline = time.monotonic() + 60
    while len(descendants(proc.pid)) < 3:  # its two workers (refits, scores) and their resource tracker are up
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.1)
    time.sleep(1.0)  # the first episode is under way (the page is served once the reference is in)
    workers = descendants(proc.pid)
    proc.send_signal(stop)
    try:
        out, _ = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:  # leave no process behind, and say so
        proc.kill()
        raise
    assert wait_gone(workers, 5.0) == set(), f"alive 5 s after {stop.name}: {workers}"
    if stop != signal.SIGKILL:  # stopped as by Ctrl-C: it says so, and what is saved
        assert proc.returncode == 0 and f"stopped ({stop.name})" in out and "are safe in" in out, out


def test_an_exception_in_the_studio_leaves_no_worker_behind(tmp_path, monkeypatch):
    """The loop fails while saving an episode: serve raises, and its worker processes are gone."""
    session = Session(tmp_path / "s", SessionConfig(demonstrator=DemonstratorSpec("expert"), hidden=(16, 16)))

    def fail(*args, **kwargs):
        raise OSError("the disk is full")

    monkeypatch.setattr(Session, "record", fail)
    before = descendants(os.getpid())
    with pytest.raises(OSError, match="the disk is full"):
        asyncio.run(serve(session, StudioOptions(countdown=0.0, speed=0.0, stop_after=3), ServerOptions(port=0)))
    # multiprocessing's resource tracker is one per interpreter, started with the first worker: it ends with
    # this process (the suite's end checks that), not with the studio
    table = processes()
    started = {p for p in descendants(os.getpid(), table) - before if "resource_tracker" not in table[p][1]}
    assert wait_gone(started, 5.0) == set(), {p: table[p][1] for p in started}


def test_deploy_studio_stops_on_sigterm(tmp_path):
    from r2bc.policies import DECENTRALIZED, Team, save_policy
    from r2bc.robot.export import export
    from r2bc.tasks import get_task

    task = get_task("robot_navigation")
    save_policy(tmp_path / "policy.pt", Team.for_task(task, DECENTRALIZED, [0], (16, 16)), task, method="r2bc")
    export(tmp_path / "policy.pt", tmp_path / "exported")
    proc, _ = _start("deploy", str(tmp_path / "exported"), "--studio", "--port", "0")
    below = descendants(proc.pid)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0 and "stopped (SIGTERM); every robot was sent zeros" in out, out
    assert wait_gone(below, 5.0) == set()


def test_train_stopped_by_sigterm_resumes_to_the_uninterrupted_results(tmp_path):
    """systemd or docker stopping ``r2bc train``: it stops as Ctrl-C does (exit 128 + 15, a line saying so),
    and the same command resumes to the rows an uninterrupted run gives."""
    args = ["train", "--method", "r2bc", "--budget", "9", "--eval-every", "3", "--seeds", "1", "--hidden", "16", "16",
            "--quiet"]
    run = lambda out: subprocess.run([sys.executable, "-m", "r2bc.cli", *args, "--out", str(out)],
                                     capture_output=True, text=True, timeout=600)
    proc = subprocess.Popen([sys.executable, "-m", "r2bc.cli", *args, "--out", str(tmp_path / "stopped")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not (tmp_path / "stopped" / "r2bc" / "state.pt").exists():
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM and "interrupted (SIGTERM); rerun the same command" in err, err
    assert run(tmp_path / "stopped").returncode == 0
    assert run(tmp_path / "whole").returncode == 0
    stopped = (tmp_path / "stopped" / "results.csv").read_text()
    assert stopped == (tmp_path / "whole" / "results.csv").read_text() and stopped.count("\n") == 4
