"""Two teachers at two browsers (``r2bc teach --teachers 2``), in real Chromium with a stubbed gamepad each: each
page takes a seat and drives its own robot through the same episode, the saved demonstration holds each seat's
stick on its own robot and nothing else, and a page closed mid-episode pauses it. ``R2BC_DOCS=docs`` writes
the screenshot the docs show."""

import os
import time
from pathlib import Path

import pytest
import torch
from test_studio_browser import CHROMIUM, GAMEPAD, LAUNCH_ARGS, _serve, _wait_card

from r2bc.storage import episodes as storage
from r2bc.storage.files import read_manifest
from r2bc.tasks import get_task

from playwright.sync_api import sync_playwright  # noqa: E402  (test_studio_browser skips without it)

pytestmark = pytest.mark.slow
HIDDEN_CARD = "document.querySelector('#card').classList.contains('hidden')"
STICKS = ([0.8, 0.3], [-0.5, -0.6])
"""Each seat's held stick (pad axes: y points down)."""


def _window(p, url):
    """A browser of its own (a person at their own machine: its window is in front, its frames run)."""
    browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    context.add_init_script(GAMEPAD)
    page = context.new_page()
    page.goto(url)
    return browser, page


def _kept(folder):
    return [r for r in read_manifest(folder / "manifest.jsonl") if r["event"] == "episode" and r["kept"]]


def _drive_to_end(pages, folder, kept: int, timeout: float = 90):
    """Until ``kept`` episodes are saved; a pause on the way (a loaded machine's frames stall past the deadman)
    is answered with A on every page, as both people would."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and len(_kept(folder)) < kept:
        for page in pages:
            if page.is_visible("#card") and page.inner_text("#card-title").startswith("Paused"):
                page.evaluate("window.__press(0)")
        time.sleep(0.3)
    assert len(_kept(folder)) >= kept, f"{kept} episodes not saved in {timeout} s"


def _through_deadzone(axes) -> torch.Tensor:
    stick = torch.tensor([axes[0], -axes[1]])  # the page's radial deadzone (0.1, rescaled); up is +y
    return stick * min(1.0, (stick.norm() - 0.1) / 0.9) / stick.norm()


def test_two_pages_take_the_two_seats_and_each_drives_its_own_robot(tmp_path):
    folder = tmp_path / "s"
    proc, url = _serve("teach", "--session", str(folder), "--port", "0", "--speed", "2", "--countdown", "1",
                       "--hidden", "16", "16", "--teachers", "2")
    browsers = []
    try:
        with sync_playwright() as p:
            b1, first = _window(p, url)
            browsers.append(b1)
            _wait_card(first, "You (seat 1) control robot 1")
            b2, second = _window(p, url)
            browsers.append(b2)
            _wait_card(second, "You (seat 2) control robot 2")
            for page, axes in zip((first, second), STICKS):
                page.evaluate(f"window.__pad.axes = [{axes[0]}, {axes[1]}, 0, 0]")
            first.evaluate("window.__press(0)")  # seat 1 is ready; seat 2 is not: nothing starts
            first.wait_for_function("document.querySelector('#card-sub').innerText.includes('seat 2: robot 2')"
                                    " && document.querySelector('#card-sub').innerText.includes('waiting for A')")
            time.sleep(1.5)
            assert first.is_visible("#card") and not _kept(folder)
            if os.environ.get("R2BC_DOCS"):
                first.screenshot(path=str(Path(os.environ["R2BC_DOCS"]) / "studio-seats.png"))
            else:
                first.screenshot(path=str(tmp_path / "studio-seats.png"))
            second.evaluate("window.__press(0)")
            first.wait_for_function(HIDDEN_CARD, timeout=15_000)  # both ready: the episode runs
            _drive_to_end((first, second), folder, kept=1)
            _wait_card(first, "You (seat 1) control robot 3")
            _wait_card(second, "Seat 2: you sit this episode out")
            first.evaluate("window.__press(0)")  # the only seat that drives this episode
            first.wait_for_function(HIDDEN_CARD, timeout=15_000)
            time.sleep(0.5)
            first.context.close()  # seat 1's page closes mid-episode
            try:
                _wait_card(second, "Paused", timeout=20)
            except Exception:
                raise AssertionError(f"no pause: {second.inner_text('#card-title')!r}, saved {_kept(folder)}")
            # a closing page hides first: the reason reads "hidden", then "closed" once its socket has gone
            time.sleep(1.0)
            assert len(_kept(folder)) == 1  # nothing of the paused episode is saved
            for browser in browsers:
                browser.close()
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
    (record,) = _kept(folder)
    assert record["agents"] == [0, 1] and record["seats"] == [0, 1]
    task = get_task("navigation")
    episode = storage.read_episode(folder / record["file"], task)
    for agent, axes in enumerate(STICKS):  # each robot carries its own seat's stick, and only that
        same = (episode.label[:, agent] - task.from_unit(_through_deadzone(axes))).abs().max(-1).values < 1e-3
        assert same.float().mean() >= 0.95, (agent, same.int().tolist())
        assert episode.kept[:, agent].any()
    assert not episode.kept[:, 2].any()  # robot 3: nobody's demonstration, its policy acted
    drivers = [(r["page"], r["seat"]) for r in read_manifest(folder / "manifest.jsonl") if r["event"] == "driver"]
    assert [seat for _, seat in drivers][:2] == [0, 1] and drivers[0][0] != drivers[1][0]
