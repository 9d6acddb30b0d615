"""The studio page in a person's hands, in a real browser (Debian's Chromium driven by Playwright, the real
``r2bc teach``): two tabs, keys pressed where they do not act, a long hold in watch mode, a restart with the page
open, a phone. ``R2BC_DOCS=docs`` writes the screenshots the README shows."""

import os
import signal
import socket
import time
from pathlib import Path

import pytest
import torch
from test_studio_browser import CHROMIUM, GAMEPAD, LAUNCH_ARGS, _output, _serve, _wait_card

from r2bc.storage import episodes as storage
from r2bc.storage.files import read_manifest
from r2bc.tasks import get_task

from playwright.sync_api import sync_playwright  # noqa: E402  (test_studio_browser skips without it)

pytestmark = pytest.mark.slow
HIDDEN_CARD = "document.querySelector('#card').classList.contains('hidden')"


def _shot(tmp_path, name: str) -> Path:
    folder = Path(os.environ["R2BC_DOCS"]) if os.environ.get("R2BC_DOCS") else tmp_path
    return folder / name


def _open(browser, url, gamepad=True, **context):
    """A window of its own (1280x800 unless told), the gamepad stubbed in, at ``url``."""
    context = browser.new_context(**{"viewport": {"width": 1280, "height": 800}, **context})
    if gamepad:
        context.add_init_script(GAMEPAD)
    page = context.new_page()
    page.goto(url)
    return page


def _episodes(folder):
    return [r for r in read_manifest(folder / "manifest.jsonl") if r["event"] == "episode"]


def _stop(proc):
    if proc.poll() is None:
        proc.terminate()
        proc.wait(timeout=30)


def _finish_episode(page, next_card: str, timeout: float = 60):
    """Until the card after the episode shows; a pause on the way (the deadman, when the machine is so busy that
    the page's frames stall for 0.3 s) is answered with A, as a person would."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        title = page.inner_text("#card-title") if page.is_visible("#card") else ""
        if next_card in title:
            return
        if title.startswith("Paused"):
            page.evaluate("window.__press(0)")
            page.wait_for_timeout(500)
        page.wait_for_timeout(100)
    raise AssertionError(f"no card {next_card!r} in {timeout} s")


def test_two_tabs_one_drives_and_keys_act_only_where_they_are_seen(tmp_path):
    """Findings 1 and 2: the second tab watches (its idle sticks never reach the demonstration); Space in the
    Replay view and A or Space under the help start nothing; the help pauses a running episode."""
    folder = tmp_path / "s"
    proc, url = _serve("teach", "--session", str(folder), "--port", "0", "--speed", "4", "--countdown", "1",
                       "--hidden", "16", "16")
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
            # two windows side by side (two tabs of one window: only the front one is seen)
            first = _open(browser, url)
            _wait_card(first, "You control robot 1")
            second = _open(browser, url)
            second.wait_for_selector("#viewer", state="visible")
            assert "this one watches" in second.inner_text("#viewer") and first.is_hidden("#viewer")
            first.evaluate("window.__pad.axes = [0.8, 0.3, 0, 0]")  # the first tab's stick, held
            second.evaluate("window.__press(0)")  # A on the watching tab: refused
            time.sleep(1.5)
            assert _episodes(folder) == []
            first.bring_to_front()  # the window the person looks at (a window behind gets no animation frames)
            first.evaluate("window.__press(0)")
            first.wait_for_function(HIDDEN_CARD, timeout=15_000)
            _finish_episode(first, "You control robot 2")
            second.bring_to_front()
            second.click("#take-control")  # handing over is explicit
            first.wait_for_selector("#viewer", state="visible")
            assert second.is_hidden("#viewer")
            # the Replay view: Space replays nothing and starts nothing
            second.click('#views button[data-view="replay"]')
            _wait_card(second, "Replay")
            second.keyboard.press("Space")
            time.sleep(1.5)
            assert len(_episodes(folder)) == 1
            second.click('#views button[data-view="teach"]')
            _wait_card(second, "You control robot 2")
            # the help open: A and Space start nothing behind it (Space closes it)
            second.keyboard.press("KeyH")
            assert second.is_visible("#help")
            second.evaluate("window.__press(0)")
            time.sleep(1.0)
            assert second.is_visible("#card-title") and second.inner_text("#card-countdown") == ""
            second.keyboard.press("Space")
            assert second.is_hidden("#help")
            time.sleep(1.0)
            assert len(_episodes(folder)) == 1 and second.inner_text("#card-countdown") == ""
            # opening the help during an episode pauses it
            second.keyboard.press("Space")
            second.wait_for_function(HIDDEN_CARD, timeout=15_000)
            second.keyboard.press("KeyH")
            _wait_card(second, "Paused")
            browser.close()
    finally:
        _stop(proc)
    records = _episodes(folder)
    assert [(r["agents"], r["kept"]) for r in records] == [([0], True)]
    episode = storage.read_episode(folder / records[0]["file"], get_task("navigation"))
    stick = torch.tensor([0.8, -0.3])  # a pad's y points down; through the page's radial deadzone (0.1, rescaled)
    stick = stick * min(1.0, (stick.norm() - 0.1) / 0.9) / stick.norm()
    driven = get_task("navigation").from_unit(stick)
    same = (episode.label[:, 0] - driven).abs().max(-1).values < 1e-3
    assert same.float().mean() >= 0.95, same.int().tolist()
    drivers = [(r["page"], r["why"]) for r in read_manifest(folder / "manifest.jsonl") if r["event"] == "driver"]
    assert [why for _, why in drivers][:2] == ["the first page to connect", "took control"]


def test_a_long_hold_in_watch_mode_spends_one_takeover(tmp_path):
    """Finding 3: holding RB past the takeover's seconds started the next one at once."""
    folder = tmp_path / "s"
    proc, url = _serve("teach", "--session", str(folder), "--port", "0", "--speed", "2", "--countdown", "1",
                       "--hidden", "16", "16", "--interventions", "2", "--intervention-seconds", "2")
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
            page = _open(browser, url)
            _wait_card(page, "You control robot 1")
            page.click('#views button[data-view="watch"]')
            _wait_card(page, "Watch the team")
            page.evaluate("window.__press(0)")
            page.wait_for_function(HIDDEN_CARD, timeout=15_000)
            page.evaluate("window.__pad.axes = [0.5, 0, 0, 0]; "
                          "window.__pad.buttons[5] = {pressed: true, touched: true, value: 1}")  # RB, held on
            page.wait_for_function("document.querySelector('#budget').innerText.includes('driving')", timeout=10_000)
            page.wait_for_function("!document.querySelector('#card').classList.contains('hidden')", timeout=30_000)
            budget = page.inner_text("#budget")
            browser.close()
    finally:
        _stop(proc)
    record = _episodes(folder)[-1]
    assert len(record["interventions"]) == 1, record["interventions"]  # one hold, one takeover
    assert "1 of 2" in budget, budget


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_page_open_across_a_restart_carries_on_and_another_sessions_page_stops(tmp_path):
    """Finding 4: a rerun made a new token, so an open page got 403 forever; SIGTERM left without a word."""
    port = str(_free_port())
    folder = tmp_path / "s"
    args = ("teach", "--session", str(folder), "--port", port, "--countdown", "1", "--hidden", "16", "16")
    proc, url = _serve(*args)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
            page = _open(browser, url)
            _wait_card(page, "You control robot 1")
            start = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
            out = _output(proc)
            assert time.monotonic() - start < 2.0 and proc.returncode == 0
            assert "stopped (SIGTERM)" in out and "safe in" in out, out
            page.wait_for_function("document.querySelector('#connection').innerText !== 'connected'", timeout=10_000)
            proc, again = _serve(*args)  # the same command again: the same link
            assert again == url
            page.wait_for_function("document.querySelector('#connection').innerText === 'connected'", timeout=15_000)
            _wait_card(page, "You control robot 1")
            _stop(proc)
            proc, other = _serve("teach", "--session", str(tmp_path / "other"), "--port", port, "--hidden", "16", "16")
            _wait_card(page, "This page belongs to another session", timeout=20)
            assert "refused" in page.inner_text("#connection")
            browser.close()
    finally:
        _stop(proc)


def test_a_phone_reaches_every_button_and_the_first_view_shows_the_arena(tmp_path):
    """Findings 6 and 7, and the pictures in docs/: the first view at 1280x800 (the arena drawn before the first
    episode, all of it on the screen), a phone (390x844, touch), and joint mode with each robot's keys."""
    folder = tmp_path / "s"
    proc, url = _serve("teach", "--session", str(folder), "--port", "0", "--countdown", "1", "--hidden", "16", "16")
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
            page = _open(browser, url)
            _wait_card(page, "You control robot 1")
            page.wait_for_function("window.r2bc.state.geometry !== null && window.r2bc.state.cur !== null")
            bar = page.eval_on_selector("#timebar", "e => e.getBoundingClientRect().bottom")
            boxes = {sel: page.eval_on_selector(sel, "e => { const r = e.getBoundingClientRect(); return [r.top, r.height]; }")
                     for sel in ("header", "#viewer", "#stage", "#world", "#timebar")}
            assert bar <= 800, boxes  # the time bar on the screen, not under its edge
            page.wait_for_timeout(300)
            page.screenshot(path=str(_shot(tmp_path, "studio-first-view.png")))
            page.close()

            page = _open(browser, url, gamepad=False, viewport={"width": 390, "height": 844}, has_touch=True,
                         is_mobile=True, device_scale_factor=2)
            _wait_card(page, "You control robot 1")
            assert page.is_visible("#touch")
            assert "on-screen stick" in page.inner_text("#card-keys") and "Tap" in page.inner_text("#card-sub")
            header = page.eval_on_selector("header", "e => e.getBoundingClientRect().height")
            assert header <= 60, header

            def box(selector):
                return page.eval_on_selector(selector, "e => { const r = e.getBoundingClientRect(); "
                                                       "return [r.left, r.top, r.right, r.bottom]; }")

            def overlap(a, b):
                return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]

            touch = box("#touch")
            for other in ("#stage", "aside", "header"):
                assert not overlap(touch, box(other)), (other, touch, box(other))
            page.screenshot(path=str(_shot(tmp_path, "studio-phone.png")))
            page.tap("#help-button")
            assert page.is_visible("#help")
            close = box("#close-help")
            top = page.evaluate("([x, y]) => document.elementFromPoint(x, y).id",
                                [(close[0] + close[2]) / 2, (close[1] + close[3]) / 2])
            assert top == "close-help", top  # nothing lies over the Close button
            page.tap("#close-help")
            assert page.is_hidden("#help")
            browser.close()
    finally:
        _stop(proc)

    folder = tmp_path / "joint"
    proc, url = _serve("teach", "--session", str(folder), "--mode", "joint", "--port", "0", "--countdown", "1",
                       "--hidden", "16", "16", "--speed", "0.5")
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
            page = _open(browser, url, gamepad=False)
            _wait_card(page, "You control every robot")
            assert "WASD" in page.inner_text("#card-keys") and "gamepads" in page.inner_text("#card-keys")
            page.keyboard.press("Space")
            page.wait_for_function(HIDDEN_CARD, timeout=15_000)
            page.keyboard.down("KeyD")
            page.keyboard.down("ArrowUp")
            page.wait_for_timeout(1500)
            readout = page.inner_text("#input-readout")
            assert "robot 1: [1.00, 0.00]" in readout and "robot 2: [0.00, 1.00]" in readout, readout
            assert "robot 3" in readout
            page.screenshot(path=str(_shot(tmp_path, "studio-joint.png")))
            browser.close()
    finally:
        _stop(proc)


def test_a_team_of_robots_that_differ_is_taught_in_the_browser(tmp_path):
    """VMAS's diff_drive: robot 1 drives forward and turns (2 actions), robot 2 pushes and rotates (3 actions,
    the third from Q and E). Each episode records what that robot's stick and keys asked for, the padding 0."""
    from test_mixed_actions import _group_expert

    task = get_task("vmas:diff_drive")
    expert = tmp_path / "expert.pt"
    _group_expert(task).save(expert, task)  # a reference to score refits against; its reward is always 0
    folder = tmp_path / "s"
    proc, url = _serve("teach", "--task", "vmas:diff_drive", "--session", str(folder), "--port", "0", "--speed", "4",
                       "--countdown", "1", "--hidden", "16", "16", "--expert", str(expert), "--accept-weak-expert")
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
            page = _open(browser, url)
            _wait_card(page, "You control robot 1")
            assert "up drives forward" in page.inner_text("#card-keys")
            page.evaluate("window.__pad.axes = [0, -0.9, 0, 0]")  # the stick pushed up: forward
            page.evaluate("window.__press(0)")
            page.wait_for_function(HIDDEN_CARD, timeout=15_000)
            _finish_episode(page, "You control robot 2")
            assert "Q and E" in page.inner_text("#card-keys")
            page.evaluate("window.__pad.axes = [0.8, 0.3, 0, 0]")
            page.keyboard.down("KeyQ")  # turn counter-clockwise: robot 2's third action
            page.evaluate("window.__press(0)")
            page.wait_for_function(HIDDEN_CARD, timeout=15_000)
            page.wait_for_timeout(800)
            readout = page.inner_text("#input-readout")
            assert "robot 2: [0.78, -0.29, 1.00]" in readout, readout
            page.screenshot(path=str(_shot(tmp_path, "studio-diff-drive.png")))
            _finish_episode(page, "You control robot 1")
            page.keyboard.up("KeyQ")
            browser.close()
    finally:
        _stop(proc)
    records = _episodes(folder)
    assert [r["agents"] for r in records] == [[0], [1]]
    deadzoned = lambda v: v * min(1.0, (v.norm() - 0.1) / 0.9) / v.norm()
    first = storage.read_episode(folder / records[0]["file"], task).label[:, 0]
    forward = torch.tensor([deadzoned(torch.tensor([0.0, 0.9]))[1], 0.0, 0.0])  # [forward, turn], padding 0
    assert ((first - forward).abs().max(-1).values < 1e-3).float().mean() >= 0.95, first[:5]
    second = storage.read_episode(folder / records[1]["file"], task).label[:, 1]
    pushed = torch.cat([deadzoned(torch.tensor([0.8, -0.3])), torch.tensor([1.0])])
    assert ((second - pushed).abs().max(-1).values < 1e-3).float().mean() >= 0.9, second[:5]
