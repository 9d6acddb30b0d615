"""End to end in a real headless browser: Debian's Chromium driven by Playwright, a gamepad stubbed into the
page, the real ``r2bc teach`` command serving it.

open the page -> card and countdown -> drive an episode -> the next robots -> refit -> next round -> discard
and re-record -> close the tab mid-episode -> reopen it and resume.
"""

import os
import re
import shutil
import subprocess
import threading
import sys
import time
from pathlib import Path

import pytest

from r2bc.storage.files import read_manifest
from r2bc.testing.browser import GAMEPAD, LAUNCH_ARGS

try:
    from playwright.sync_api import sync_playwright
except ImportError:
    if os.environ.get("CI"):
        raise
    pytest.skip("playwright is not installed (pip install -e '.[test]')", allow_module_level=True)
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None:
    if os.environ.get("CI"):
        raise RuntimeError("CI needs Debian's chromium for the browser test (apt-get install -y chromium)")
    pytest.skip("no chromium on this machine (apt-get install -y chromium)", allow_module_level=True)

pytestmark = pytest.mark.slow


def _serve(*args: str):
    """Start ``r2bc <args>`` and read the page's URL from what it prints: (process, url)."""
    proc = subprocess.Popen([sys.executable, "-m", "r2bc.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    said = []
    while True:
        line = proc.stdout.readline()
        said.append(line)
        if not line:
            proc.kill()
            raise AssertionError(f"r2bc {args[0]} exited before printing its URL:\n{''.join(said)[-3000:]}")
        found = re.search(r"open (http://\S+)", line)
        if found:
            # what it prints from here on is read as it comes: a pipe nobody reads fills (a loaded machine's late
            # ticks are logged) and the command blocks on its next write, which looks like a hang at its stop
            proc.said = said
            proc.reader = threading.Thread(target=lambda: said.extend(proc.stdout), daemon=True)
            proc.reader.start()
            return proc, found.group(1)


def _output(proc) -> str:
    """Everything a command started by ``_serve`` printed, once it has exited."""
    proc.reader.join(timeout=10)
    return "".join(proc.said)


def _teach(folder, *args: str):
    """``r2bc teach`` on a session folder, small policies, a free port: (process, url)."""
    return _serve("teach", "--session", str(folder), "--port", "0", "--hidden", "16", "16", *args)


def _context(p, init: str = GAMEPAD):
    """Chromium and a desktop-sized context with ``init`` (the stubbed gamepad) in every page: (browser, context)."""
    browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
    context = browser.new_context(viewport={"width": 1200, "height": 860})
    context.add_init_script(init)
    return browser, context


def _card(page) -> str:
    return page.inner_text("#card-title")


def _wait_card(page, text, timeout=60):
    page.wait_for_function("t => document.querySelector('#card-title').innerText.includes(t) && "
                           "!document.querySelector('#card').classList.contains('hidden')", arg=text,
                           timeout=timeout * 1000)


def test_a_person_teaches_in_the_browser(tmp_path):
    folder = tmp_path / "alice"
    proc, url = _teach(folder, "--speed", "8", "--countdown", "1")
    try:
        with sync_playwright() as p:
            browser, context = _context(p)
            page = context.new_page()
            page.goto(url)
            assert "token" not in page.url  # exchanged for a cookie and dropped from the address bar
            _wait_card(page, "You control robot 1 (blue)")
            assert "Press A" in page.inner_text("#card-sub")
            page.evaluate("window.__press(0)")  # A
            page.wait_for_function("document.querySelector('#card-countdown').innerText !== ''", timeout=10_000)
            page.evaluate("window.__pad.axes = [0.9, 0.3, 0, 0]")  # drive right and a little down
            page.wait_for_function("document.querySelector('#card').classList.contains('hidden')", timeout=10_000)
            for robot in ("2 (orange)", "3 (green)"):
                _wait_card(page, f"You control robot {robot}")
                page.evaluate("window.__press(0)")
            _wait_card(page, "You control robot 1 (blue)")  # round 2
            page.wait_for_function("document.querySelector('#version').innerText === 'v1'", timeout=60_000)
            page.wait_for_function("window.r2bc.state.scores.length >= 1", timeout=60_000)
            assert page.inner_text("#round") == "2"
            page.evaluate("window.__press(0)")
            page.wait_for_function("document.querySelector('#card').classList.contains('hidden')", timeout=10_000)
            page.evaluate("window.__pad.axes = [-0.6, -0.6, 0, 0]")
            page.wait_for_timeout(400)
            shot = Path(os.environ.get("R2BC_SCREENSHOT", tmp_path / "studio.png"))
            page.screenshot(path=str(shot))  # round 2, robot 1 driven, the others on their first policies
            page.keyboard.press("Backspace")  # discard and re-record, from the keyboard
            _wait_card(page, "You control robot 1 (blue)")
            assert page.inner_text("#round") == "2"
            page.evaluate("window.__press(0)")
            page.wait_for_function("document.querySelector('#card').classList.contains('hidden')", timeout=10_000)
            page.wait_for_timeout(300)
            page.close()  # closed mid-episode: the studio pauses
            page = context.new_page()
            page.goto(url)
            _wait_card(page, "Paused: the page")  # hidden, then closed: either pauses it
            page.keyboard.press("Space")  # go on
            _wait_card(page, "You control robot 2 (orange)")
            stats = page.evaluate("({sent: window.r2bc.stats.sent, states: window.r2bc.stats.states})")
            assert stats["sent"] > 10
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    manifest = read_manifest(folder / "manifest.jsonl")
    episodes = [(r["index"], r["agents"], r["kept"]) for r in manifest if r["event"] == "episode"]
    assert episodes == [(0, [0], True), (1, [1], True), (2, [2], True), (3, [0], False), (3, [0], True)]
    assert [r["version"] for r in manifest if r["event"] == "refit"] == [1]
    assert shot.stat().st_size > 10_000


DELAYED_SOCKET = """
// a slow link, inside the page (Chromium's network throttling does not delay WebSocket frames): every frame the
// page sends leaves 200 ms late, every frame it receives is handed to it 200 ms late, in order
(() => {
  const Real = window.WebSocket, DELAY = 200;
  window.WebSocket = class extends Real {
    send(data) { setTimeout(() => { if (this.readyState === 1) super.send(data); }, DELAY); }
    set onmessage(fn) { super.onmessage = (event) => setTimeout(() => fn(event), DELAY); }
    get onmessage() { return super.onmessage; }
  };
})();
// flip the stick at the first frame the page shows tick 30 (window.__flipAt: the tick it saw then)
(function watch() {
  const S = window.r2bc && window.r2bc.state;
  if (S && S.attempt != null && S.tick >= 30 && window.__flipAt == null && !S.card?.phase?.startsWith("count")) {
    window.__pad.axes = [-0.9, 0, 0, 0]; window.__flipAt = S.tick;
  }
  requestAnimationFrame(watch);
})();
"""


def test_over_a_slow_link_the_labels_are_what_the_person_did_while_seeing_each_step(tmp_path):
    """200 ms each way: the stick held from before the countdown and flipped when the page shows tick 30. The saved
    labels flip at step 30 (the state the person saw), not when the flip reached the studio; no zero rows at the
    start; no deadman pause; the page says the network is slow."""
    import numpy as np

    from r2bc.storage.episodes import read_episode
    from r2bc.tasks import get_task

    folder = tmp_path / "slow"
    proc, url = _teach(folder, "--speed", "1", "--countdown", "1")
    try:
        with sync_playwright() as p:
            browser, context = _context(p, GAMEPAD + DELAYED_SOCKET)
            page = context.new_page()
            page.goto(url)
            _wait_card(page, "You control robot 1 (blue)")
            page.evaluate("window.__pad.axes = [0.9, 0, 0, 0]")  # held before the countdown, and through it
            page.wait_for_function("document.querySelector('#network').innerText.includes('slow network')",
                                   timeout=10_000)
            page.evaluate("window.__press(0)")
            page.wait_for_function("window.__flipAt != null", timeout=30_000)
            page.wait_for_timeout(1000)
            shot = Path(os.environ.get("R2BC_SCREENSHOT_SLOW", tmp_path / "studio-slow.png"))
            page.screenshot(path=str(shot))
            flip_at = page.evaluate("window.__flipAt")
            _wait_card(page, "You control robot 2 (orange)", timeout=60)
            network = page.inner_text("#network")
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert flip_at == 30, flip_at
    assert "slow network" in network and "ms round trip" in network, network
    manifest = [r for r in read_manifest(folder / "manifest.jsonl") if r["event"] == "episode"]
    assert [(r["index"], r["kept"]) for r in manifest] == [(0, True)], manifest  # no pause, no discard
    timing = manifest[0]["timing"]
    assert timing["delay_ticks_max"] >= 3 and timing["rtt_ms_median"] >= 390, timing  # 400 ms round trip
    episode = read_episode(folder / "episodes" / "episode_00000.parquet", get_task("navigation"))
    label, action = episode.label[:, 0, 0].numpy(), episode.action[:, 0, 0].numpy()
    assert (label[:29] > 0).all() and (label[32:] < 0).all(), np.round(label[:40], 2)  # the flip at 30 (+-1)
    assert (action[:3] != 0).all() and (label[:3] != 0).all()  # the held stick drove the first ticks
    assert (action[30:33] > 0).all() and (action[38:] < 0).all()  # applied late, as it was
    assert (episode.delay[5:, 0] >= 3).all(), episode.delay[:, 0]


def test_a_watching_tab_says_another_page_drives_and_the_time_bar_starts_afresh(tmp_path):
    """Two tabs: the second's card says another page drives (not "You control robot 1 · Press A") and shows no
    keys; after an episode the time bar does not keep its last "0.1 s left"; Replay's panel says replaying."""
    folder = tmp_path / "two"
    proc, url = _teach(folder, "--speed", "8", "--countdown", "0.5")
    try:
        with sync_playwright() as p:
            browser, context = _context(p)
            first = context.new_page()
            first.goto(url)
            _wait_card(first, "You control robot 1 (blue)")
            second = context.new_page()
            second.goto(url)
            _wait_card(second, "Another page drives robot 1")
            assert "Take control" in second.inner_text("#card-sub") and second.inner_text("#card-keys") == ""
            assert second.inner_text("#controlled") == "nobody: this page watches"
            shot = Path(os.environ.get("R2BC_SCREENSHOT_VIEWER", tmp_path / "viewer.png"))
            second.screenshot(path=str(shot))
            first.bring_to_front()
            first.evaluate("window.__pad.axes = [0.5, 0.5, 0, 0]")
            first.evaluate("window.__press(0)")
            _wait_card(first, "You control robot 2 (orange)")
            _wait_card(second, "Another page drives robot 2")
            assert first.inner_text("#timetext") == "", first.inner_text("#timetext")
            first.click("#views button[data-view=replay]")
            first.wait_for_function("document.querySelector('#round').innerText === 'replaying'", timeout=10_000)
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_a_supervisor_watches_a_deployment_and_takes_over_a_robot_in_the_browser(tmp_path):
    """r2bc deploy --studio: the arena live, the Teach view gone, d-pad right selects robot 2, RB held with the
    stick forward takes it over for its seconds; the log records it; the run ends with the robots stopped."""
    import pandas as pd

    from r2bc.policies import DECENTRALIZED, Team, save_policy
    from r2bc.robot.export import export
    from r2bc.storage.deployments import read_log
    from r2bc.tasks import get_task

    task = get_task("robot_navigation")
    team = Team.for_task(task, DECENTRALIZED, [0], (16, 16))
    save_policy(tmp_path / "policy.pt", team, task, method="r2bc")
    folder = export(tmp_path / "policy.pt", tmp_path / "exported")
    proc, url = _serve("deploy", str(folder), "--studio", "--port", "0", "--runs", "1", "--steps", "80",
                       "--interventions", "1", "--intervention-seconds", "2", "--tracking-noise", "0.002")
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
            context = browser.new_context(viewport={"width": 1200, "height": 860})
            context.add_init_script(GAMEPAD)
            page = context.new_page()
            page.goto(url)
            _wait_card(page, "Deployment 1")
            assert page.is_hidden('#views button[data-view="teach"]')
            assert "start the robots" in page.inner_text("#card-sub")
            page.evaluate("window.__press(15)")  # d-pad right: robot 2
            page.evaluate("window.__press(0)")  # A
            page.wait_for_function("document.querySelector('#card').classList.contains('hidden')", timeout=15_000)
            page.evaluate("window.__pad.axes = [0, -1, 0, 0]; "  # stick forward, RB held
                          "window.__pad.buttons[5] = {pressed: true, touched: true, value: 1}")
            page.wait_for_function("document.querySelector('#budget').innerText.includes('driving')", timeout=20_000)
            assert "robot 2 (orange)" in page.inner_text("#budget") and "0 of 1" in page.inner_text("#budget")
            time.sleep(0.5)
            shot = Path(os.environ.get("R2BC_DEPLOY_SCREENSHOT", tmp_path / "deploy.png"))
            page.screenshot(path=str(shot))
            # the last card, or (once the command has exited) the page saying the deployment has stopped
            page.wait_for_function("['Done: 1 deployments', 'not reachable'].some(t => "
                                   "document.querySelector('#card-title').innerText.includes(t))", timeout=30_000)
            browser.close()
        assert proc.wait(timeout=30) == 0
        out = _output(proc)
        assert "deployment 1: 80 ticks (the run's steps are done); 1 takeovers" in out, out
    finally:
        if proc.poll() is None:
            proc.kill()
    log_path = folder / "deployments" / "deployment_00000.parquet"
    log = pd.read_parquet(log_path)
    taken = log[log.source == "intervention"]
    takeover = read_log(log_path, task)[1]["interventions"]
    assert set(taken.agent) == {1} and len(takeover) == 1, takeover
    # 2 s at 10 Hz, robot 2 only; on a machine so loaded that the page's input went stale, the deadman ends it
    assert len(taken) == 20 or takeover[0]["ended"].startswith("no input"), takeover
    assert (taken.action.map(lambda a: a[0]) > 0).all()  # driven forward
