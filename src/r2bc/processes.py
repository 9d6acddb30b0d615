"""Processes: one torch thread, background workers that end with their parent, and the signals that stop a
long-running command.

- ``set_threads``: r2bc's tensors are small; one torch thread unless ``R2BC_THREADS`` says otherwise.
- ``Worker``: one background process for one kind of job (the studio's refits and scores). It watches its
  parent through a pipe whose far end only the parent holds: when the parent dies — ``kill -9`` included,
  where nothing of the parent runs any more — the pipe closes and the worker exits within a second, so no
  worker outlives the command that started it.
- ``signals_interrupt``: SIGTERM (systemd, ``docker stop``) and SIGHUP (a dropped SSH session) end a command
  the way Ctrl-C does, so that its ``finally`` blocks run: robots get zeros, files are closed, workers stop.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Callable, Optional

#: Workers run at a lower priority than the live loop: on a machine with few cores a refit must never take the
#: core a tick needs.
BACKGROUND_NICENESS = 10


#: A live loop a person works with (the studio's ticks) raises its priority to this where the system allows it
#: (root, CAP_SYS_NICE, or an RLIMIT_NICE that permits it): above the person's browser and all else running.
LIVE_NICENESS = -10


def run_as_live_loop() -> int:
    """Raise this process's priority for a live loop where permitted; returns the niceness it runs at."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, min(LIVE_NICENESS, os.getpriority(os.PRIO_PROCESS, 0)))
    except PermissionError:
        pass  # an ordinary user: the default priority, still above r2bc's batch work and workers
    return os.getpriority(os.PRIO_PROCESS, 0)


def run_as_batch_work() -> None:
    """Lower this process's priority (and its children's) to the workers': batch commands (train, sweep,
    experts, eval) yield the CPU to a live loop on the same machine — a person teaching while a sweep runs
    (benchmarks/studio.py --load). Alone on a machine they run as fast as before. ``R2BC_NICENESS`` overrides
    (0 keeps the default priority)."""
    os.nice(int(os.environ.get("R2BC_NICENESS", BACKGROUND_NICENESS)))


def set_threads() -> None:
    """One torch thread unless R2BC_THREADS says otherwise.

    r2bc's tensors are small: a second thread buys little, and when the other core is busy (an expert training
    beside an experiment, CI) OpenMP's waiting turns 10-microsecond ops into milliseconds — measured 8x slower
    collection with 2 threads on a loaded 2-core machine (benchmarks/speed.py --quick: 617 vs 10,902 env-steps/s).
    """
    import torch

    torch.set_num_threads(int(os.environ.get("R2BC_THREADS", "1")))


def _exit_with_parent(lifeline) -> None:
    """In the worker: block on the lifeline; the parent never writes to it, so it returns only once every
    copy of the far end is closed — the parent has exited or was killed."""
    try:
        lifeline.recv()
    except (EOFError, OSError):
        pass
    os._exit(0)


def _init_worker(lifeline, niceness: int, init: Optional[Callable]) -> None:
    # Ctrl-C in a terminal reaches the whole process group: the parent stops its workers (close, or the
    # lifeline), so a worker's own KeyboardInterrupt would only print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with_parent, args=(lifeline,), daemon=True, name="r2bc-lifeline").start()
    set_threads()
    if niceness:  # absolute: below the live loop however high it runs (raising a niceness is always allowed)
        os.setpriority(os.PRIO_PROCESS, 0, max(niceness, os.getpriority(os.PRIO_PROCESS, 0)))
    if init is not None:
        init()


class Worker:
    """Background processes (one unless ``processes`` says more) for one kind of job: ``submit(fn, job)`` runs
    ``fn(job)`` there (fn and job must pickle). The processes exit with their parent (module docstring) and on
    ``close``."""

    def __init__(self, warm_up: Optional[Callable] = None, niceness: int = BACKGROUND_NICENESS, processes: int = 1):
        context = multiprocessing.get_context("spawn")  # a fork of a process with threads (uvicorn) can deadlock
        lifeline, self._lifeline = context.Pipe(duplex=False)  # the worker reads; only this process can write
        self.pool = ProcessPoolExecutor(max_workers=processes, mp_context=context, initializer=_init_worker,
                                        initargs=(lifeline, niceness, warm_up))
        self.pool.submit(os.getpid)  # start the process now, not when the first real job needs it
        # the reading end stays open here until close: a pool of several starts its processes as jobs come, and
        # each gets its copy at its start (it never stops the workers' end from closing: that waits on writers)
        self._reading_end = lifeline

    def submit(self, fn: Callable, job) -> Future:
        return self.pool.submit(fn, job)

    def close(self) -> None:
        """Stop the worker now: a job in flight is abandoned (its result would be for a studio that closed)."""
        processes = list((getattr(self.pool, "_processes", None) or {}).values())  # None once shut down
        self.pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            if process.is_alive():
                process.terminate()
        for process in processes:
            process.join(timeout=5)
        self._lifeline.close()
        self._reading_end.close()


class Interrupted(KeyboardInterrupt):
    """A stop asked for by a signal other than SIGINT (its name in ``str``)."""


_received: list[str] = []  # the signals that asked this process to stop, in the order they came


def stop_reason(stop: KeyboardInterrupt) -> str:
    """The signal behind a KeyboardInterrupt: its name for SIGTERM / SIGHUP, '' for Ctrl-C."""
    return str(stop) or (_received[-1] if _received else "")


@contextlib.contextmanager
def signals_interrupt(signals=(signal.SIGTERM, signal.SIGHUP)):
    """Within the block, these signals stop the command as Ctrl-C does; outside it, the previous handlers are
    back. In the main thread only (where Python delivers signals).

    Inside ``asyncio.run`` the signal takes Ctrl-C's own path there — the main task is cancelled, so every
    ``finally`` of the coroutines runs and the servers close in order — and the KeyboardInterrupt that
    ``asyncio.run`` raises names the signal through ``stop_reason``. Elsewhere it raises ``Interrupted``."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def raise_interrupted(signum, frame):
        name = signal.Signals(signum).name
        _received.append(name)
        on_sigint = signal.getsignal(signal.SIGINT)
        if callable(on_sigint) and on_sigint is not signal.default_int_handler:
            on_sigint(signal.SIGINT, frame)  # asyncio.run's handler: cancel the main task
            return
        raise Interrupted(name)

    # a signal the parent chose to ignore stays ignored: under ``nohup`` a closed terminal must not stop the run
    previous = {s: signal.signal(s, raise_interrupted) for s in signals if signal.getsignal(s) is not signal.SIG_IGN}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@contextlib.contextmanager
def signals_deferred(signals=(signal.SIGINT, signal.SIGTERM, signal.SIGHUP)):
    """Within the block, these signals are noted (``_received``) and otherwise wait: for work that must finish
    once it has begun — the robots' zeros and the deployment's log — however impatient the second Ctrl-C.
    In the main thread only; elsewhere the block just runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, lambda signum, frame: _received.append(signal.Signals(signum).name))
                for s in signals}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
