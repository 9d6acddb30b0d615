"""``r2bc study run`` in a real browser (Debian's Chromium, Playwright), as a lab runs it: the experimenter enrols
two participants; the first walks the whole study (consent, practice, two conditions in the studio, each with its
TLX, a break, SUS, a comment, thanks); the second's server is killed (SIGKILL, from outside) while they teach,
the same command is started again, and their page carries on by itself where they were; they then stop taking
part, and what they did is kept. ``R2BC_DOCS=docs`` writes the walk's key pages for the README."""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from test_studio_browser import CHROMIUM, GAMEPAD, LAUNCH_ARGS

from r2bc.session import Session
from r2bc.storage.files import read_manifest

from playwright.sync_api import sync_playwright  # noqa: E402  (test_studio_browser skips without it)

pytestmark = pytest.mark.slow
TLX_KEYS = ("mental", "physical", "temporal", "performance", "effort", "frustration")
PLAN = {"title": "Round-robin against joint (browser test)", "task": "navigation",
        "conditions": [{"name": "round-robin", "mode": "round-robin"}, {"name": "joint", "mode": "joint"}],
        "minutes_per_condition": 0.17, "practice_episodes": 1, "break_seconds": 1,
        "consent": "You will teach three simulated robots, twice, for a few seconds each, with gamepads (two where "
                   "you drive every robot at once). Nothing names you."}
SECOND_PAD = ("const second = {...window.__pad, index: 1, id: 'Xbox 360 Controller (stub 2)'};"
              "navigator.getGamepads = () => [window.__pad, second];")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``r2bc study run`` as a lab starts it; what it prints is read as it comes (a pipe never fills)."""

    def __init__(self, *args: str):
        self.proc = subprocess.Popen([sys.executable, "-m", "r2bc.cli", "study", "run", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines: list[str] = []
        self.url = None
        for line in self.proc.stdout:
            self.lines.append(line)
            found = re.search(r"open (http://\S+)", line)
            if found:
                self.url = found.group(1)
                break
        assert self.url, "r2bc study run exited before printing its URL:\n" + "".join(self.lines)
        self.reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True)
        self.reader.start()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:  # a hang: where every thread is (r2bc.cli's SIGUSR1), then kill
                self.proc.send_signal(signal.SIGUSR1)
                time.sleep(2)
                self.proc.kill()
                self.proc.wait(timeout=10)
                raise AssertionError("r2bc study run did not stop within 30 s of SIGTERM:\n" + "".join(self.lines))
        return self.proc.returncode


def _shot(page, tmp_path, name, **kw):
    folder = Path(os.environ["R2BC_DOCS"]) if os.environ.get("R2BC_DOCS") else tmp_path
    page.screenshot(path=str(folder / name), **kw)


def _where(page, text, timeout=90):
    page.wait_for_function("t => document.querySelector('#where').innerText.includes(t)", arg=text,
                           timeout=timeout * 1000)


READY: list[float] = []
"""Seconds from each teaching step shown to its studio's first card, in order (the first measures the references
once; every later one reads them back, and one that follows questions or a break was started while they were
answered: measured 0.2, 1.4 and 0.2 s here)."""


def _studio(page):
    """The studio's frame, once it shows a card for the next episode."""
    shown = time.monotonic()
    page.wait_for_function("document.querySelector('#studio').getAttribute('src') && "
                           "!document.querySelector('#teach').classList.contains('hidden')", timeout=60_000)
    end = time.monotonic() + 60
    while time.monotonic() < end:
        frames = [f for f in page.main_frame.child_frames if f.url.startswith("http") and f.url.endswith("/")]
        if frames:
            try:
                frames[0].wait_for_function(
                    "document.querySelector('#card-title') && document.querySelector('#card-title').innerText"
                    ".includes('You control') && !document.querySelector('#card').classList.contains('hidden')",
                    timeout=5_000)
                READY.append(time.monotonic() - shown)
                return frames[0]
            except Exception:  # the frame navigated (its studio restarted): look again
                pass
        page.wait_for_timeout(200)
    raise AssertionError("no studio card in the participant's page")


def _teach(page, shot=None, tmp_path=None):
    """Drive the studio's episode: hold the stick, press A; a screenshot of the page mid-episode."""
    frame = _studio(page)
    frame.evaluate("window.__pad.axes = [0.6, 0.2, 0.3, -0.4]")
    if "every robot" in frame.inner_text("#card-title"):  # joint: refused with one gamepad, not the keyboard
        frame.wait_for_function("document.querySelector('#card-sub').innerText.includes('taught with 2 gamepads')")
        frame.press("body", "Space")
        frame.wait_for_timeout(300)
        assert not frame.evaluate("document.querySelector('#card').classList.contains('hidden')")
        frame.evaluate(SECOND_PAD)
    frame.evaluate("window.__press(0)")
    if shot:
        frame.wait_for_function("document.querySelector('#card').classList.contains('hidden')", timeout=30_000)
        page.wait_for_timeout(1200)
        _shot(page, tmp_path, shot)
    return frame


def _tlx(page, value):
    page.wait_for_selector("#tlx")
    for key in TLX_KEYS:
        page.check(f'input[name="{key}"][value="{value}"]')
    page.click("#send")


def _participant(browser, url):
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    context.add_init_script(GAMEPAD)  # the init script runs in the studio's frame too
    page = context.new_page()
    page.goto(url)
    return page


def _answers(folder, pid):
    return [r for r in read_manifest(folder / "responses.jsonl") if r["participant"] == pid]


def test_a_participant_walks_the_study_and_another_resumes_after_a_kill_then_withdraws(tmp_path):
    READY.clear()
    folder, plan = tmp_path / "study", tmp_path / "plan.json"
    plan.write_text(json.dumps(PLAN))
    port = str(_free_port())
    args = (str(folder), "--plan", str(plan), "--port", port, "--speed", "6", "--countdown", "1")
    server = Server(*args)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
            experimenter = browser.new_context(viewport={"width": 1280, "height": 700}).new_page()
            experimenter.goto(server.url)
            links = []
            for pid in ("P01", "P02"):
                experimenter.click("#enrol")
                experimenter.wait_for_function("t => document.querySelector('#enrolled').innerText.includes(t)",
                                               arg=pid)
                links.append(re.search(r"open (\S+)", experimenter.inner_text("#enrolled")).group(1))
            assert json.loads((folder / "participants" / "P02" / "participant.json").read_text())["order"] == \
                ["joint", "round-robin"]  # the balanced Latin square: the second participant the other order

            # ---- P01: the whole walk -----------------------------------------------------------------------
            page = _participant(browser, links[0])
            page.wait_for_selector("#agree")
            assert PLAN["consent"] in page.inner_text("#step")
            _shot(page, tmp_path, "study-consent.png")
            page.click("#agree")
            _where(page, "Practice")
            frame = _teach(page)
            # a condition is teaching only: its person-minutes are all demonstrations
            assert frame.is_hidden('#views button[data-view="watch"]') and frame.is_hidden('#views button[data-view="replay"]')
            _where(page, "Part 1 of 2")
            _teach(page, "study-condition.png", tmp_path)
            assert "of teaching left" in page.inner_text("#timer") or "Time is up" in page.inner_text("#timer")
            _where(page, "Part 1 of 2: questions")
            page.click("#send")  # nothing ticked: refused on the page, nothing recorded
            assert "Please answer" in page.inner_text("#tlx .error")
            for key in TLX_KEYS:
                page.check(f'input[name="{key}"][value="35"]')
            _shot(page, tmp_path, "study-tlx.png", full_page=True)
            page.click("#send")
            page.wait_for_selector("#continue:not([disabled])", timeout=15_000)
            page.click("#continue")
            _where(page, "Part 2 of 2")
            _teach(page)
            _tlx(page, 60)
            page.wait_for_selector("#sus")
            for i in range(1, 11):
                page.check(f'input[name="sus{i}"][value="{4 if i % 2 else 2}"]')
            _shot(page, tmp_path, "study-sus.png", full_page=True)
            page.click("#send")
            page.fill("#comment", "Driving one robot at a time was easier.")
            page.click("#finish")
            _where(page, "Thank you")
            _shot(page, tmp_path, "study-thanks.png")
            print(f"teaching steps ready after {', '.join(f'{s:.1f}' for s in READY)} s")
            assert len(READY) == 3 and max(READY[1:]) <= 5.0, READY  # each step after the first ready in 5 s

            answers = _answers(folder, "P01")
            kinds = [r["instrument"] for r in answers]
            assert kinds.count("consent") == 1 and kinds.count("tlx") == 12 and kinds.count("break") == 1
            assert kinds.count("sus") == 10 and kinds.count("comment") == 1 and not any(r["simulated"] for r in answers)
            assert {r["value"] for r in answers if r["condition"] == "round-robin" and r["instrument"] == "tlx"} == {35}
            assert {r["value"] for r in answers if r["condition"] == "joint" and r["instrument"] == "tlx"} == {60}
            record = json.loads((folder / "participants" / "P01" / "participant.json").read_text())
            assert record["status"] == "completed" and "name" not in record
            for condition in ("practice", "round-robin", "joint"):
                session = Session.open(folder / "participants" / "P01" / condition)
                assert session.demos == 1 and session.config.demonstrator.kind == "person"
            assert Session.open(folder / "participants" / "P01" / "joint").scores  # joint: refit after its round

            # ---- P02: killed while teaching, resumed by the same command, then withdraws -------------------
            page = _participant(browser, links[1])
            page.wait_for_selector("#agree")
            page.click("#agree")
            _where(page, "Practice")
            _teach(page)
            _where(page, "Part 1 of 2")
            frame = _teach(page)
            frame.wait_for_function("document.querySelector('#card').classList.contains('hidden')", timeout=30_000)
            server.proc.kill()  # SIGKILL mid-episode: no finally runs
            server.proc.wait(timeout=10)
            page.wait_for_selector("#offline", state="visible", timeout=15_000)
            _shot(page, tmp_path, "study-offline.png")
            server = Server(*args)  # the same command again, the same port
            page.wait_for_selector("#offline", state="hidden", timeout=30_000)
            _where(page, "Part 1 of 2")
            _teach(page)  # the episode in flight was lost: the same robot and start again
            _where(page, "Part 1 of 2: questions")
            _tlx(page, 80)
            page.wait_for_selector("#continue")
            page.click("#stop")
            page.fill("#reason", "had to leave")
            page.click("#withdraw")
            page.wait_for_function("document.querySelector('#step').innerText.includes('stopped taking part')")
            experimenter.reload()
            experimenter.wait_for_function("document.querySelector('#row-P02') && "
                                           "document.querySelector('#row-P02').innerText.includes('withdrawn')")
            experimenter.wait_for_function("document.querySelector('#row-P01').innerText.includes('completed')")
            _shot(experimenter, tmp_path, "study-experimenter.png")
            browser.close()

        answers = _answers(folder, "P02")
        assert sum(r["instrument"] == "tlx" and r["condition"] == "joint" for r in answers) == 6
        withdrawal = [r for r in answers if r["instrument"] == "withdrawal"]
        assert len(withdrawal) == 1 and withdrawal[0]["value"]["by"] == "participant"
        assert withdrawal[0]["value"]["reason"] == "had to leave" and withdrawal[0]["value"]["at"] == "break"
        assert json.loads((folder / "participants" / "P02" / "participant.json").read_text())["status"] == "withdrawn"
        joint = Session.open(folder / "participants" / "P02" / "joint")
        assert joint.demos == 1 and joint.scores  # the killed episode is not kept; the one after it is
    finally:
        assert server.stop() == 0, "".join(server.lines)  # SIGTERM: a clean stop

    report = subprocess.run([sys.executable, "-m", "r2bc.cli", "study", "report", str(folder)], capture_output=True,
                            text=True, timeout=300)
    assert report.returncode == 0, report.stderr
    outcomes = (folder / "report" / "outcomes.csv").read_text().splitlines()
    assert len(outcomes) == 1 + 3  # P01's two conditions, P02's first
