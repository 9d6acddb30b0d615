"""How long ``r2bc teach`` takes to end on a signal, with a page connected and an episode under way.

    python benchmarks/shutdown.py [SIGINT|SIGTERM|SIGHUP ...]

Starts the real command on a fresh session, connects as the page does (its token cookie, its origin), starts an
episode and drives it for 2 s, sends the signal and prints the seconds from the signal to the process's exit,
with the exit status and the command's last words.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time

import websockets

from r2bc.web.server import COOKIE


async def _drive_then_signal(proc, host: str, token: str, sig: signal.Signals) -> float:
    async with websockets.connect(f"ws://{host}/ws", origin=f"http://{host}",
                                  additional_headers={"Cookie": f"{COOKIE}={token}"}) as ws:
        await ws.recv()
        await ws.send(json.dumps({"type": "start"}))
        for i in range(60):
            await ws.send(json.dumps({"type": "input", "seq": i + 1, "actions": [[0.5, 0.0]]}))
            await asyncio.sleep(1 / 30)
        start = time.monotonic()
        proc.send_signal(sig)
        try:
            async for _ in ws:
                pass
        except websockets.ConnectionClosed:
            pass
        while proc.poll() is None:
            await asyncio.sleep(0.01)
        return time.monotonic() - start


def measure(sig: signal.Signals) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen([sys.executable, "-m", "r2bc.cli", "teach", "--session", f"{tmp}/s", "--port", "0",
                                 "--hidden", "16", "16"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            for line in proc.stdout:
                found = re.search(r"open http://([^/]+)/\?token=(\S+)", line)
                if found:
                    break
            seconds = asyncio.run(_drive_then_signal(proc, found.group(1), found.group(2), sig))
            last = proc.stdout.read().strip().splitlines()[-1:]
            print(f"{sig.name}: exit {proc.returncode} after {seconds:.2f} s; {' '.join(last)}")
        finally:
            if proc.poll() is None:
                proc.kill()


if __name__ == "__main__":
    for name in sys.argv[1:] or ["SIGINT", "SIGTERM", "SIGHUP"]:
        measure(signal.Signals[name])
