import os
import signal

import r2bc  # noqa: F401  (first: it chooses torch's batch-invariant kernels before torch is imported)

import pytest

from r2bc.demonstrators import ExpertDemonstrator
from r2bc.experts import load_expert
from r2bc.processes import set_threads
from r2bc.tasks import get_task, make_env, reset_episodes
from r2bc.testing.process_table import descendants, orphans, processes, wait_gone

set_threads()


@pytest.fixture(scope="session")
def nav():
    return get_task("navigation")


@pytest.fixture(scope="session")
def nav_expert(nav):
    return load_expert(nav)


@pytest.fixture(scope="session")
def nav_demonstrator(nav_expert):
    return ExpertDemonstrator(nav_expert)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A sweep-shaped folder holding one small navigation run: R2BC, JBC and offline R2BC, 2 seeds, 6 demos."""
    from r2bc.experiment.run import RunConfig, run_experiment

    sweep = tmp_path_factory.mktemp("sweep")
    run_experiment(RunConfig(task="navigation", methods=("r2bc", "jbc", "offline_noop"), budget=6, seeds=2,
                             eval_every=6, hidden=(16, 16)), sweep / "navigation", progress=False)
    return sweep


def obs_dim(task):
    return reset_episodes(make_env(task, 1), [0])[0].shape[-1]


def pytest_sessionstart(session):
    session.config.processes_before = set(processes())
    # the suite sends SIGHUP to the commands it starts and expects them to stop; a suite started under nohup
    # would hand them SIGHUP ignored, which r2bc respects (r2bc.processes.signals_interrupt), and they would not
    if hasattr(signal, "SIGHUP") and signal.getsignal(signal.SIGHUP) == signal.SIG_IGN:
        signal.signal(signal.SIGHUP, signal.SIG_DFL)


def pytest_sessionfinish(session, exitstatus):
    """The suite leaves no process behind: everything a test started has ended (after a grace of 5 s), and no
    worker, Ray or browser process was orphaned on the way."""
    table = processes()  # multiprocessing's resource tracker is this interpreter's own: it ends with pytest
    left = wait_gone({p for p in descendants(os.getpid(), table) if "resource_tracker" not in table[p][1]}, 5.0)
    stray = orphans(session.config.processes_before)
    stray = {p: c for p, c in stray.items() if p in wait_gone(stray, 5.0)}
    if left or stray:
        table = processes()
        lines = [f"  {p}: {table.get(p, (0, '?'))[1][:160]}" for p in sorted(left | set(stray))]
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.write_line("the suite left processes behind:\n" + "\n".join(lines), red=True)
        session.exitstatus = 1
