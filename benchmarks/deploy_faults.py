"""Every fault of r2bc.testing.deploy_faults, measured from the fake rosbridge server's side, as the README's table.

    python benchmarks/deploy_faults.py [--out results/deploy-faults] [--repeat 3]

For each fault: what r2bc did, and the time from the fault becoming detectable to every robot's Twists at
zero for good (the worst of ``--repeat`` runs), the largest command sent, whether every Twist was finite and
whether the log was written. Writes ``faults.json`` (every run) and ``faults.md`` (the table).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import tempfile
import time
from pathlib import Path

from r2bc.testing import deploy_faults as faults

#: fault -> (what r2bc does, what the time to zero is measured from)
WHAT = {
    "poses stop": ("stale 0.5 s after the last pose (by its stamp): every robot stopped; fresh poses resume them",
                   "the last pose 0.5 s old"),
    "poses with 2 s old stamps": ("refused as older than the newest pose, which goes stale: every robot stopped",
                                  "the first 2-s-old stamp"),
    "a frozen tracker (same pose, new stamps)": ("unchanged for 0.3 s while commanded to move: stale until it "
                                                 "changes; every robot stopped", "the last real pose (the freeze)"),
    "clock 5 s ahead (--clock-offset -5), then a 2 s lag mid-run": (
        "the stated offset checked at start; the offset never follows a lag up, so the lagged poses are 2 s old: "
        "every robot stopped, and stays so", "the first lagged pose"),
    "two robots under one id (a ghost marker)": (
        "each pose the robot cannot have driven to (> 2x the firmware's 0.2 m/s + 2 cm) refused; 3 in 1 s: that "
        "robot implausible (stale), every robot stopped", "the ghost's first pose"),
    "poses 2 s old from the first one": ("start refused (the clocks disagree by 2 s, or the tracker lags: "
                                         "both unsafe), remedies named; zeros to every robot; log of 0 ticks; exit 2",
                                         "the command's start"),
    "tracker clock 5 s ahead": ("start refused (stamps 5 s ahead of our clock), remedies named; zeros; log; exit 2",
                                "the command's start"),
    "tracker clock 5 s ahead (--clock-offset 0)": ("the same: 0 is what is assumed anyway, and checked",
                                                   "the command's start"),
    "a robot id never published": ("start refused after --pose-timeout (2 s), the silent topic named; zeros to every "
                                   "configured robot; log; exit 2", "the command's start"),
    "a pose topic that appears after 3 s": ("the same; with --pose-timeout 5 it starts", "the command's start"),
    "one id given twice": ("start refused before any pose: zeros to the ids given; log; exit 2",
                           "the command's start"),
    "two robots under one id from the start": ("start refused: the topic's poses jump; zeros; log; exit 2",
                                               "the command's start"),
    "SIGTERM": ("the loop stops as on Ctrl-C: zeros, confirmed by a ping; log; exit 143", "the signal"),
    "SIGHUP": ("the same; exit 129", "the signal"),
    "SIGINT+SIGINT": ("the second signal waits until the zeros and the log are done; exit 130", "the first signal"),
    "the connection drops (rosbridge restarts)": ("link lost: zeros over a new connection, confirmed; log; exit 2",
                                                  "the drop"),
    "the server stops answering (SIGSTOP)": ("no answer to a ping for 0.5 s: link lost, said at once; zeros "
                                             "unconfirmed, so it names the firmware's 1 s timeout; log; exit 2",
                                             "the freeze"),
    "the server closes and stops listening": ("link lost; no way to the robots: says the firmware's 1 s timeout is "
                                              "the only safety left; log; exit 2", "the close"),
    "bunched poses (pairs 2 ms apart), 2 mm noise": ("velocities from stamps, differenced over >= 50 ms, filtered, "
                                                     "bounded by the firmware's 0.2 m/s", "—"),
    "malformed messages and a rosbridge status": ("each refused and counted (status logged); the reader and the run "
                                                  "go on", "—"),
}


def scenarios(controller, exported, repeat: int):
    """(run, times): each fault and how often to run it (the frozen tracker worst of 10: its bound is tight)."""
    yield (lambda: faults.poses_stop(controller)), repeat
    yield (lambda: faults.stamps_two_seconds_old(controller)), repeat
    yield (lambda: faults.frozen_tracker(controller)), max(repeat, 10)
    yield (lambda: faults.lag_mid_run_clock_ahead(controller)), repeat
    yield (lambda: faults.ghost_on_one_id(controller)), repeat
    yield (lambda: faults.stamps_old_from_the_start(exported)), repeat
    yield (lambda: faults.clock_ahead(exported)), repeat
    yield (lambda: faults.clock_ahead(exported, "--clock-offset", "0")), repeat
    yield (lambda: faults.id_never_published(exported)), repeat
    yield (lambda: faults.topic_appears_late(exported)), repeat
    yield (lambda: faults.duplicate_id(exported)), repeat
    yield (lambda: faults.ghost_from_the_start(exported)), repeat
    for signals, name in (([signal.SIGTERM], "SIGTERM"), ([signal.SIGHUP], "SIGHUP"),
                          ([signal.SIGINT, signal.SIGINT], "SIGINT+SIGINT")):
        yield (lambda signals=signals, name=name: faults.signalled(exported, signals, name)), repeat
    yield (lambda: faults.link_drops(controller)), repeat
    yield (lambda: faults.server_frozen(controller)), repeat
    yield (lambda: faults.server_gone(controller)), repeat
    yield (lambda: faults.bunched_noisy_poses(controller)), repeat
    yield (lambda: faults.malformed_messages(controller)), repeat


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="results/deploy-faults")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    from r2bc.robot.runtime import load
    from r2bc.storage.stamps import PendingStamp, script_command

    # `r2bc deploy --link rosbridge` subprocesses, the export they drive (rosbridge is imported lazily: named) and
    # the fault scenarios with their fake server, read now
    stamp = PendingStamp(script_command(), ("r2bc.robot.commands", "r2bc.robot.rosbridge", "r2bc.robot.export",
                                            "r2bc.testing.deploy_faults"))

    exported = faults.hard_driving_export(Path(tempfile.mkdtemp()))
    controller = load(exported)
    started = time.monotonic()
    runs = []
    for make, times in scenarios(controller, exported, args.repeat):
        for r in range(times):
            m = make()
            row = {"fault": m.fault, "did": m.did, "to_zero_s": m.to_zero, "max_v": m.max_v, "max_w": m.max_w,
                   "refused_start": m.notes.get("refused_start", False), "returncode": m.notes.get("returncode"),
                   "every_robot_zero": m.notes.get("every_robot_zero"), "rows": m.notes.get("rows"),
                   "finite": m.finite, "log": m.log, "by_firmware": m.notes.get("by_firmware", False),
                   "max_seen_speed": m.notes.get("max_seen_speed"), "unstamped_speed": m.notes.get("unstamped"),
                   "reported_after_s": m.notes.get("reported_after"), "refused": (m.notes.get("health") or {}).get("refused")}
            runs.append(row)
            print(f"{m.fault}: {m.to_zero:.3f} s to zero; {m.did[:120]}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "faults.json").write_text(json.dumps(runs, indent=1, default=str))
    lines = ["| fault | what r2bc does | measured from | time to every robot at zero (worst of n) | largest command | "
             "log |", "|---|---|---|---|---|---|"]
    for fault in dict.fromkeys(r["fault"] for r in runs):
        rows = [r for r in runs if r["fault"] == fault]
        worst = max(r["to_zero_s"] for r in rows)
        n = f" (n = {len(rows)})"
        if rows[0]["refused_start"]:
            when = ("zeros only, to every robot, at the refusal" if all(r["every_robot_zero"] for r in rows) else
                    "NOT zeros only") + f": {worst:.2f} s after the start{n}"
        elif rows[0]["by_firmware"]:
            when = f"{worst:.2f} s: by the firmware's timeout (nothing reaches the robots){n}"
        elif math.isnan(worst):
            speeds = [r["max_seen_speed"] for r in rows if r["max_seen_speed"] is not None]
            when = (f"— (no stop needed; velocity seen at most {max(speeds):.3f} m/s, {max(r['unstamped_speed'] or 0 for r in rows):.3f} "
                    f"without stamps)" if rows[0]["unstamped_speed"] is not None else "— (no stop needed)")
        else:
            when = f"{worst:.3f} s{n}"
            if rows[0]["reported_after_s"] is not None:
                when += f" (link reported dead {max(r['reported_after_s'] for r in rows):.2f} s after the freeze)"
        v, w = max(r["max_v"] for r in rows), max(r["max_w"] for r in rows)
        finite = all(r["finite"] for r in rows)
        does, since = WHAT.get(fault, ("", ""))
        lines.append(f"| {fault} | {does} | {since} | {when} | {v:.3f} m/s, {w:.2f} rad/s"
                     f"{'' if finite else ', NaN!'} | {'yes' if all(r['log'] for r in rows) else 'NO'} |")
    lines += ["", f"Measured at the fake rosbridge server (r2bc.testing.fake_rosbridge) on this machine by "
                  f"`python benchmarks/deploy_faults.py --repeat {args.repeat}` in {(time.monotonic() - started) / 60:.1f} min "
                  "(the frozen tracker at least 10 times). A refused start's time is from the command's start to its "
                  "zeros (the wait for poses and the clocks' second included). The profile's limits: 0.15 m/s, "
                  "2.0 rad/s."]
    (out / "faults.md").write_text("\n".join(lines) + "\n")
    stamp.write(out)  # the code these numbers came from
    print("\n".join(lines))


if __name__ == "__main__":
    main()
