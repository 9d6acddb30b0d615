"""How the teaching studio keeps time, measured end to end. Not a test: it takes about three minutes.

    python benchmarks/studio.py [--episodes 3] [--sim-episodes 7] [--load] [--person-only] [--out FILE]

(1) A person at the page: the real ``r2bc teach`` command, the page in headless Chromium (Debian's) with a
    gamepad stubbed in and its stick moving, navigation at real time (10 Hz), while another process refits a
    team on 48 demonstrations over and over (a refit running during the measured episodes). Measures:
    - tick_late_max_ms: how late the latest tick started against its deadline (the server's own record of
      each episode, in the session's manifest);
    - input_to_applied_p95_ms: from the page sending an input to the page receiving the first state in which
      the server applied it or a newer one (the page stamps each input, the server echoes the sequence number
      it applied); one control period (100 ms) bounds it, plus the round trip;
    - page_fps: animation frames the page drew per second while the episodes ran.
(2) The simulated person at real time: ``r2bc teach --demonstrator expert`` on 10 s navigation episodes with
    the default 3 s countdown; everything between two episodes counts (countdown, saving, waiting for a refit).
    - demos_per_hour: demonstrations finished per hour of wall time.
With ``--load`` a sweep (``r2bc sweep --profile quick``, restarted whenever it finishes) runs beside both, as
when a lab runs its experiments on the machine a person teaches on.
Prints each figure on a line of its own at the end; ``--out`` also writes what it printed to FILE (the README's
timing blocks are results/studio-timing/quiet.txt and load.txt).

``--long``: how a refit keeps up with a teaching hour. A simulated person's session (the task's expert with a
0.25 s reaction delay and stick noise 0.1) on navigation and transport, grown to about 1,000 demonstrations.
At 50, 200, 500 and 1,000 (the round that ends there or just after) the last demonstration of a round is saved
with ``Session.record`` and the studio's own background jobs (r2bc.studio.background: the worker processes of
``r2bc teach``) refit after every round, as in a session; measured: the refit's latency, from the round's last
demonstration saved to the new policies swapped in (acting from the next episode), and how long the person waits
for it before the next round (its countdown, 3 s, runs meanwhile: max(0, latency - 3 s)) as a share of a round
(N episodes of 10 s, each with its 3 s countdown). The demonstrations are collected in one batch beforehand (the
other robots standing still), so that 1,000 of them take seconds instead of the hours a person needs; every
refit runs as the studio runs it. Ends with ``refit_latency_s_at_1000: X`` (the larger of the two tasks).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from r2bc.storage.files import read_manifest
from r2bc.testing.browser import GAMEPAD, LAUNCH_ARGS


SAID: list[str] = []


def say(line: str) -> None:
    """Print a line of the benchmark's findings, kept for --out."""
    SAID.append(line)
    print(line, flush=True)


def refit_forever(stop) -> None:
    """A refit of 3 decentralized policies on 48 navigation demonstrations, again and again (one core, at the
    priority of the studio's refit worker)."""
    import torch

    from r2bc.buffer import Buffers
    from r2bc.collect import Roles, collect
    from r2bc.demonstrators import ExpertDemonstrator
    from r2bc.experts import load_expert
    from r2bc.fit import FitSettings, fit
    from r2bc.policies import Team, TeamShape
    from r2bc.processes import BACKGROUND_NICENESS, set_threads
    from r2bc.tasks import get_task

    set_threads()
    os.nice(BACKGROUND_NICENESS)  # as the studio's own refit worker runs
    task = get_task("navigation")
    expert = ExpertDemonstrator(load_expert(task))
    batch = collect(task, torch.arange(48).view(1, 48) + 500, Roles(expert))
    demos = Buffers.empty(1, task.horizon, 3, 18, 2).add(batch)
    i = 0
    while not stop.is_set():
        fit(Team("decentralized", [i], TeamShape(3, 18, 2)), demos, FitSettings(), fit_index=i)
        i += 1


def start_teach(folder: Path, *args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "r2bc.cli", "teach", "--session", str(folder), "--port", "0",
                             *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    while True:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError("r2bc teach exited before printing its URL")
        found = re.search(r"open (http://\S+)", line)
        if found:
            return proc, found.group(1)


def percentile(values, q):
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(math.ceil(q * len(ordered))) - 1)]


def person_at_the_page(folder: Path, episodes: int) -> dict:
    from playwright.sync_api import sync_playwright

    stop = multiprocessing.get_context("spawn").Event()
    load = multiprocessing.get_context("spawn").Process(target=refit_forever, args=(stop,))
    load.start()
    proc, url = start_teach(folder, "--countdown", "1")
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=LAUNCH_ARGS)
            context = browser.new_context(viewport={"width": 1200, "height": 860})
            context.add_init_script(GAMEPAD)
            page = context.new_page()
            page.goto(url)
            # the stick sweeps a circle, so that inputs keep changing
            page.evaluate("setInterval(() => { const t = performance.now() / 1000; "
                          "window.__pad.axes = [0.8 * Math.cos(t), 0.8 * Math.sin(t), 0, 0]; }, 20)")
            page.wait_for_function("document.querySelector('#card-title').innerText.includes('You control')")
            page.evaluate("window.r2bc.stats.latencies.length = 0")
            start_frames = None
            for n in range(episodes):
                page.evaluate("window.__press(0)")
                page.wait_for_function("document.querySelector('#card').classList.contains('hidden')",
                                       timeout=30_000)
                if start_frames is None:
                    page.evaluate("window.r2bc.stats.latencies.length = 0; window.r2bc.stats.frames.length = 0; "
                                  "window.r2bc.stats.frameWork.length = 0")
                    start_frames = time.perf_counter()
                page.wait_for_function(f"window.r2bc.state.scores !== undefined && "
                                       f"!document.querySelector('#card').classList.contains('hidden') && "
                                       f"document.querySelector('#demos').innerText.startsWith('{n + 1} ')",
                                       timeout=60_000)
            stats = page.evaluate("({lat: window.r2bc.stats.latencies, frames: window.r2bc.stats.frames, "
                                  "work: window.r2bc.stats.frameWork})")
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        stop.set()
        load.join(timeout=30)
    frames = stats["frames"]
    records = [r for r in read_manifest(folder / "manifest.jsonl") if r["event"] == "episode" and r["kept"]]
    return {"tick_late_max_ms": max(r["timing"]["tick_late_max_ms"] for r in records),
            "tick_late_p99_ms": max(r["timing"]["tick_late_p99_ms"] for r in records),
            "step_ms_median": sorted(r["timing"]["step_ms_median"] for r in records)[len(records) // 2],
            "input_to_applied_p50_ms": percentile(stats["lat"], 0.5),
            "input_to_applied_p95_ms": percentile(stats["lat"], 0.95), "inputs_measured": len(stats["lat"]),
            "page_fps": (len(frames) - 1) / ((frames[-1] - frames[0]) / 1000), "episodes": len(records),
            "frame_work_ms_median": percentile(stats["work"], 0.5), "frame_work_ms_p95": percentile(stats["work"], 0.95),
            "latest_ticks": [r["timing"].get("tick_late_worst") for r in records],
            "niceness": records[0]["timing"].get("niceness")}


def simulated_person_at_real_time(folder: Path, episodes: int) -> dict:
    proc, _ = start_teach(folder, "--demonstrator", "expert", "--budget", str(episodes))
    out, _ = proc.communicate(timeout=episodes * 30 + 120)
    if proc.returncode != 0:
        raise RuntimeError(out)
    records = [r for r in read_manifest(folder / "manifest.jsonl") if r["event"] == "episode" and r["kept"]]
    span = records[-1]["ended"] - records[0]["ended"]  # from one episode's end to the last one's
    return {"demos_per_hour": (len(records) - 1) / span * 3600, "seconds_per_demo": span / (len(records) - 1),
            "episode_seconds": sum(r["ended"] - r["started"] for r in records[1:]) / (len(records) - 1)}


def cpu_seconds(pid: int) -> float:
    """CPU time a live process and its waited-for children used so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(int(x) for x in fields[11:15]) / os.sysconf("SC_CLK_TCK")


def sweep_forever(folder: Path, stop, used: list) -> None:
    """``r2bc sweep --profile quick`` again and again (a fresh results folder each time) until ``stop``; appends
    each sweep's CPU seconds to ``used``, so that the load can be shown to have run."""
    n = 0
    while not stop.is_set():
        n += 1
        proc = subprocess.Popen([sys.executable, "-m", "r2bc.cli", "sweep", "--profile", "quick", "--out",
                                 str(folder / f"sweep-{n}")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        seconds = 0.0
        while proc.poll() is None and not stop.is_set():
            try:
                seconds = cpu_seconds(proc.pid)
            except (OSError, IndexError):
                pass
            time.sleep(0.2)
        used.append(seconds)
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)


def measure(tmp: Path, args) -> tuple[dict, dict]:
    """(1) and (2), each printed as it ends."""
    page = person_at_the_page(tmp / "person", args.episodes)
    say(f"(1) a person at the page, {page['episodes']} episodes, a refit running beside: ticks late by at "
          f"most {page['tick_late_max_ms']:.2f} ms (p99 {page['tick_late_p99_ms']:.2f}), a tick's step "
          f"{page['step_ms_median']:.1f} ms median; input -> applied p50 {page['input_to_applied_p50_ms']:.0f} "
          f"ms over {page['inputs_measured']} inputs; {page['page_fps']:.0f} frames/s (the page's script "
          f"{page['frame_work_ms_median']:.1f} ms a frame, p95 {page['frame_work_ms_p95']:.1f}); the latest ticks of each "
          f"episode [tick, ms late]: {page['latest_ticks']}; the loop at niceness {page['niceness']}")
    if args.person_only:
        return page, None
    sim = simulated_person_at_real_time(tmp / "simulated", args.sim_episodes)
    say(f"(2) the simulated person at real time: {sim['seconds_per_demo']:.1f} s per demonstration "
          f"({sim['episode_seconds']:.1f} s of it in the episode)")
    return page, sim


LONG_POINTS = (50, 200, 500, 1000)


def long_session(task_name: str, folder: Path, points=LONG_POINTS) -> list[dict]:
    """The refit latency at each of ``points`` demonstrations of one growing session (module docstring)."""
    import asyncio

    import torch

    from r2bc.collect import collect
    from r2bc.demonstrators import ExpertDemonstrator, Imperfections, SimulatedPerson
    from r2bc.evaluate import still_actor
    from r2bc.experts import load_expert
    from r2bc.rollout import Episodes, Roles
    from r2bc.session import Session, SessionConfig
    from r2bc.studio.background import BackgroundJobs
    from r2bc.studio.live import DEMONSTRATOR, POLICY
    from r2bc.tasks import get_task, observation_size

    task = get_task(task_name)
    session = Session(folder, SessionConfig(task=task.name, seed=0))
    N = task.n_agents
    ends = [math.ceil(p / N) * N for p in points]  # the round that ends at or just after each point
    plans = [_plan(session, e) for e in range(ends[-1])]
    expert = load_expert(task, obs_dim=observation_size(task))
    person = SimulatedPerson(ExpertDemonstrator(expert), task, Imperfections(reaction_delay=0.25, stick_noise=0.1))
    seeds = torch.tensor([[p.seed for p in plans]])
    drives = torch.zeros(1, len(plans), N, dtype=torch.bool)
    for e, p in enumerate(plans):
        drives[0, e, list(p.drives)] = True
    started = time.monotonic()
    batch = collect(task, seeds, Roles(person, drives=drives, others=still_actor(task)))
    say(f"{task.name}: {len(plans)} demonstrations collected in {time.monotonic() - started:.0f} s")
    one = lambda e: Episodes(*(getattr(batch, f)[:, e : e + 1] if getattr(batch, f) is not None else None
                               for f in ("obs", "action", "label", "keep", "driven", "alive", "reward", "success",
                                         "probe", "final_distance")))

    def record(e: int) -> None:
        source = torch.where(batch.driven[0, e], DEMONSTRATOR, POLICY)
        session.record(plans[e], one(e), source, torch.full_like(batch.action[0, e], math.nan), time.time())

    async def teach() -> list[dict]:
        """Every round's demonstrations saved, then its refit by the studio's worker, as a session runs."""
        jobs = BackgroundJobs(session)
        await jobs.start()
        await asyncio.sleep(5)  # the worker processes up and warm, as in a studio that has run a while
        rows = []
        try:
            while session.demos < ends[-1]:
                for _ in range(N):
                    record(session.demos)  # the round's demonstrations; its last one just saved:
                saved = time.monotonic()
                jobs.maybe_refit()
                while session.version < session.refits_due:
                    await jobs.poll(True, _nothing, dict, block=True)
                latency = time.monotonic() - saved
                if session.demos in ends:
                    round_seconds = N * (task.episode_seconds + 3.0)
                    rows.append({"task": task.name, "demos": session.demos, "latency_s": latency,
                                 "wait_share": max(0.0, latency - 3.0) / round_seconds})
                    say(f"{task.name} at {session.demos} demonstrations: refit latency {latency:.2f} s; the "
                        f"person waits {100 * rows[-1]['wait_share']:.1f}% of a round")
        finally:
            jobs.close()
        return rows

    started = time.monotonic()
    rows = asyncio.run(teach())
    say(f"{task.name}: {session.version} refits to {session.demos} demonstrations in "
        f"{time.monotonic() - started:.0f} s")
    return rows


def _plan(session, e: int):
    """Demonstration e's plan, as the session gives it when e demonstrations are in (its seed and who drives are
    fixed by its index): r2bc.session.Session.demonstration_plan."""
    if hasattr(session, "demonstration_plan"):
        return session.demonstration_plan(e)
    from r2bc.session import Plan  # an r2bc from before it (the benchmark's "before" runs)
    from r2bc.tasks import TRAIN_NAMESPACE, episode_seed

    s = session.schedule
    return Plan("demonstration", e, s.round_of(e), s.drives(e), episode_seed(TRAIN_NAMESPACE, session.config.seed, e),
                s.refits_due(e))


async def _nothing(message):
    pass


def long_main(args) -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for task in args.tasks:
            rows += long_session(task, Path(tmp) / task, args.points)
    at_end = [r for r in rows if r["demos"] >= max(args.points)]
    say(f"refit_latency_s_at_{max(args.points)}: {max(r['latency_s'] for r in at_end):.2f}")
    say(f"wait_share_at_{max(args.points)}: {max(r['wait_share'] for r in at_end):.3f}")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("\n".join(SAID) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=3, help="episodes a person drives in (1)")
    parser.add_argument("--sim-episodes", type=int, default=7, help="episodes the simulated person gives in (2)")
    parser.add_argument("--load", action="store_true", help="a sweep runs beside the studio all along")
    parser.add_argument("--person-only", action="store_true", help="(1) only")
    parser.add_argument("--out", help="also write what this prints to this file")
    parser.add_argument("--long", action="store_true", help="the refit's latency in a session grown to 1,000 "
                                                             "demonstrations (module docstring)")
    parser.add_argument("--points", type=int, nargs="+", default=list(LONG_POINTS), help="--long: where to measure")
    parser.add_argument("--tasks", nargs="+", default=["navigation", "transport"], help="--long: which tasks")
    args = parser.parse_args()
    if args.long:
        long_main(args)
        return

    with tempfile.TemporaryDirectory() as tmp:
        if args.load:
            import threading

            stop_sweep, used, load_started = threading.Event(), [], time.monotonic()
            sweeper = threading.Thread(target=sweep_forever, args=(Path(tmp), stop_sweep, used))
            sweeper.start()
            time.sleep(20)  # the sweep past its start-up, into its experiments
        try:
            measured = measure(Path(tmp), args)
        finally:
            if args.load:
                stop_sweep.set()
                sweeper.join()
                say(f"the sweep beside it: {sum(used):.0f} CPU-s in {time.monotonic() - load_started:.0f} s "
                      f"({len(used)} sweep(s)), at niceness 10 as r2bc's batch work runs")
    page, sim = measured
    say(f"tick_late_max_ms: {page['tick_late_max_ms']:.2f}")
    say(f"input_to_applied_p95_ms: {page['input_to_applied_p95_ms']:.1f}")
    say(f"page_fps: {page['page_fps']:.1f}")
    if sim is not None:
        say(f"demos_per_hour: {sim['demos_per_hour']:.0f}")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("\n".join(SAID) + "\n")


if __name__ == "__main__":
    main()
