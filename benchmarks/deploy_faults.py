"""Every fault of tests/deploy_faults.py, measured from the fake rosbridge server's side, as the README's table.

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
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import deploy_faults as faults  # noqa: E402

WHAT = {
    "poses stop": "stale 0.5 s after the last pose (by its stamp): every robot stopped; fresh poses resume them",
    "poses with 2 s old stamps": "refused as older than the newest pose, which goes stale: every robot stopped",
    "a frozen tracker (same pose, new stamps)": "unchanged for 0.5 s while commanded to move: stale until it "
                                                "changes; every robot stopped",
    "SIGTERM": "the loop stops as on Ctrl-C: zeros, confirmed by a ping; log; exit 143",
    "SIGHUP": "the same; exit 129",
    "SIGINT+SIGINT": "the second signal waits until the zeros and the log are done; exit 130",
    "the connection drops (rosbridge restarts)": "link lost: zeros over a new connection, confirmed; log; exit 2",
    "the server stops answering (SIGSTOP)": "no answer to a ping for 0.5 s: link lost, said at once; zeros "
                                            "unconfirmed, so it names the firmware's 1 s timeout; log; exit 2",
    "the server closes and stops listening": "link lost; no way to the robots: says the firmware's 1 s timeout is "
                                             "the only safety left; log; exit 2",
    "bunched poses (pairs 2 ms apart), 2 mm noise": "velocities from stamps, differenced over >= 50 ms, filtered, "
                                                    "bounded by the firmware's 0.2 m/s",
    "malformed messages and a rosbridge status": "each refused and counted (status logged); the reader and the run "
                                                 "go on",
}


def scenarios(controller, exported):
    yield lambda: faults.poses_stop(controller)
    yield lambda: faults.stamps_two_seconds_old(controller)
    yield lambda: faults.frozen_tracker(controller)
    for signals, name in (([signal.SIGTERM], "SIGTERM"), ([signal.SIGHUP], "SIGHUP"),
                          ([signal.SIGINT, signal.SIGINT], "SIGINT+SIGINT")):
        yield lambda signals=signals, name=name: faults.signalled(exported, signals, name)
    yield lambda: faults.link_drops(controller)
    yield lambda: faults.server_frozen(controller)
    yield lambda: faults.server_gone(controller)
    yield lambda: faults.bunched_noisy_poses(controller)
    yield lambda: faults.malformed_messages(controller)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="results/deploy-faults")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    from r2bc.robot.runtime import load

    exported = faults.hard_driving_export(Path(tempfile.mkdtemp()))
    controller = load(exported)
    started = time.monotonic()
    runs = []
    for make in scenarios(controller, exported):
        for r in range(args.repeat):
            m = make()
            row = {"fault": m.fault, "did": m.did, "to_zero_s": m.to_zero, "max_v": m.max_v, "max_w": m.max_w,
                   "finite": m.finite, "log": m.log, "by_firmware": m.notes.get("by_firmware", False),
                   "max_seen_speed": m.notes.get("max_seen_speed"), "unstamped_speed": m.notes.get("unstamped"),
                   "reported_after_s": m.notes.get("reported_after"), "refused": (m.notes.get("health") or {}).get("refused")}
            runs.append(row)
            print(f"{m.fault}: {m.to_zero:.3f} s to zero; {m.did[:120]}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "faults.json").write_text(json.dumps(runs, indent=1, default=str))
    lines = ["| fault | what r2bc does | time to every robot at zero (worst of %d) | largest command | log |" % args.repeat,
             "|---|---|---|---|---|"]
    for fault in dict.fromkeys(r["fault"] for r in runs):
        rows = [r for r in runs if r["fault"] == fault]
        worst = max(r["to_zero_s"] for r in rows)
        if rows[0]["by_firmware"]:
            when = f"{worst:.2f} s: by the firmware's timeout (nothing reaches the robots)"
        elif math.isnan(worst):
            speeds = [r["max_seen_speed"] for r in rows if r["max_seen_speed"] is not None]
            when = (f"— (no stop needed; velocity seen at most {max(speeds):.3f} m/s, {max(r['unstamped_speed'] or 0 for r in rows):.3f} "
                    f"without stamps)" if rows[0]["unstamped_speed"] is not None else "— (no stop needed)")
        else:
            when = f"{worst:.3f} s"
            if rows[0]["reported_after_s"] is not None:
                when += f" (link reported dead {max(r['reported_after_s'] for r in rows):.2f} s after the freeze)"
        v, w = max(r["max_v"] for r in rows), max(r["max_w"] for r in rows)
        finite = all(r["finite"] for r in rows)
        lines.append(f"| {fault} | {WHAT.get(fault, '')} | {when} | {v:.3f} m/s, {w:.2f} rad/s"
                     f"{'' if finite else ', NaN!'} | {'yes' if all(r['log'] for r in rows) else 'NO'} |")
    lines += ["", f"Measured at the fake rosbridge server (tests/fake_rosbridge.py) on this machine by "
                  f"`python benchmarks/deploy_faults.py --repeat {args.repeat}` in {(time.monotonic() - started) / 60:.1f} min; "
                  "detectable: the last pose 0.5 s old (poses stop, frozen tracker), the first 2 s old stamp, the "
                  "signal, the drop, the freeze. The profile's limits: 0.15 m/s, 2.0 rad/s."]
    (out / "faults.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
