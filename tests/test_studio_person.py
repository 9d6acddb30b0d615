"""The studio in a person's hands, over real sockets: one page drives and the others watch; input acts only in
a view that shows it; a simulated person never races the clock, however busy the machine is."""

import asyncio
import json
import os
import stat
import subprocess
import sys
import threading
import time

import pytest
from r2bc.testing.extras import needs
import torch

needs("fastapi")
websockets = needs("websockets")

from r2bc.testing.studio_helpers import with_server  # noqa: E402

from r2bc.demonstrators import DemonstratorSpec, Imperfections  # noqa: E402
from r2bc.options import ServerOptions  # noqa: E402
from r2bc.session import Session, SessionConfig  # noqa: E402
from r2bc.storage import episodes as storage  # noqa: E402
from r2bc.storage.files import read_manifest  # noqa: E402
from r2bc.studio.timing import StudioOptions  # noqa: E402
from r2bc.tasks import get_task  # noqa: E402
from r2bc.web.server import COOKIE, TOKEN_FILE, folder_token  # noqa: E402


class Page:
    """One browser tab, as the server sees it: a websocket with the session's cookie, and every message it got."""

    def __init__(self, ws):
        self.ws, self.got = ws, []

    @classmethod
    async def open(cls, server):
        ws = await websockets.connect(server.ws_url, origin=server.origin,
                                      additional_headers={"Cookie": f"{COOKIE}={server.token}"})
        page = cls(ws)
        page.reader = asyncio.ensure_future(page._read())
        return page

    async def _read(self):
        try:
            async for text in self.ws:
                self.got.append(json.loads(text))
        except websockets.ConnectionClosed:
            pass

    async def until(self, test, timeout=20.0):
        """The first message (from now on or already received and not yet consumed) for which ``test`` holds."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for i, msg in enumerate(self.got):
                if test(msg):
                    del self.got[: i + 1]
                    return msg
            await asyncio.sleep(0.01)
        raise AssertionError(f"no such message in {timeout} s; last: {self.got[-3:]}")

    def send(self, msg: dict):
        return self.ws.send(json.dumps(msg))

    async def close(self):
        await self.ws.close()
        await self.reader


def _is(kind, **fields):
    return lambda m: m["type"] == kind and all(m.get(k) == v for k, v in fields.items())


async def _sticks(page: Page, actions, stop: asyncio.Event):
    """What a page does while it is open: its sticks, 30 times a second (also the deadman's heartbeat)."""
    seq = 0
    while not stop.is_set():
        seq += 1
        await page.send({"type": "input", "seq": seq, "actions": actions})
        await asyncio.sleep(1 / 30)


def test_a_second_page_watches_and_its_idle_sticks_never_reach_a_demonstration(tmp_path):
    """Finding 1: a second tab's zero-input heartbeat overwrote half of the first tab's demonstration."""
    async def body(server, studio):
        first = await Page.open(server)
        assert (await first.until(_is("role")))["driving"] is True
        second = await Page.open(server)
        assert (await second.until(_is("role")))["driving"] is False
        await second.send({"type": "start"})  # a viewer's press of A
        refused = await second.until(_is("error"))
        assert "another page drives" in refused["message"]
        assert studio.phase == "ready"
        stop = asyncio.Event()
        sticks = [asyncio.ensure_future(_sticks(first, [[0.8, -0.4]], stop)),
                  asyncio.ensure_future(_sticks(second, [[0.0, 0.0]], stop))]
        await first.send({"type": "start"})
        assert (await second.until(_is("episode_start")))["plan"]["drives"] == [0]  # the viewer sees it too
        await second.until(_is("state"))
        end = await first.until(_is("episode_end"), timeout=30)
        stop.set()
        await asyncio.gather(*sticks)
        assert end["kept"] is True
        # handing over is explicit, and the manifest says who drove
        await second.send({"type": "take_control"})
        assert (await second.until(_is("role")))["driving"] is True
        assert (await first.until(_is("role")))["driving"] is False
        await first.send({"type": "start"})
        assert "another page drives" in (await first.until(_is("error")))["message"]
        await first.close()
        await second.close()
        return studio

    studio = with_server(tmp_path / "s", body, StudioOptions(countdown=0.0, speed=4.0))
    manifest = read_manifest(tmp_path / "s" / "manifest.jsonl")
    assert [(r["page"], r["why"]) for r in manifest if r["event"] == "driver"] == [
        (0, "the first page to connect"), (1, "took control")]
    record = next(r for r in manifest if r["event"] == "episode")
    episode = storage.read_episode(tmp_path / "s" / record["file"], studio.task)
    driven = studio.task.from_unit(torch.tensor([0.8, -0.4]))
    same = (episode.label[:, 0] - driven).abs().max(-1).values < 1e-6
    assert same.float().mean() >= 0.95, same.int().tolist()  # the first page's input on (nearly) every step


def test_taking_control_mid_episode_pauses_and_the_new_driver_gets_a_countdown(tmp_path):
    """Finding 4: "Take control" from a second tab mid-episode carried on, and 64 of 100 saved steps were that
    tab's idle zeros. Now the episode pauses; the new driver resumes it with A, after a countdown, and only its
    input (from then on) is in the demonstration."""
    async def body(server, studio):
        first = await Page.open(server)
        await first.until(_is("role"))
        second = await Page.open(server)
        await second.until(_is("role"))
        stop = asyncio.Event()
        sticks = [asyncio.ensure_future(_sticks(first, [[0.8, -0.4]], stop)),
                  asyncio.ensure_future(_sticks(second, [[-0.5, 0.5]], stop))]
        await first.send({"type": "start"})
        await second.until(lambda m: m["type"] == "state" and m["tick"] >= 20)
        await second.send({"type": "take_control"})
        paused = await second.until(lambda m: m["type"] == "card" and m["phase"] == "paused")
        assert "another page took control" in paused["pause_reason"]
        tick = studio.episode.t
        await asyncio.sleep(0.5)
        assert studio.phase == "paused" and studio.episode.t == tick  # nothing moves until the new driver says so
        await second.send({"type": "start"})
        assert (await second.until(lambda m: m["type"] == "card" and m["phase"] == "countdown"))
        end = await second.until(_is("episode_end"), timeout=30)
        stop.set()
        await asyncio.gather(*sticks)
        assert end["kept"] is True
        await first.close()
        await second.close()
        return tick

    tick = with_server(tmp_path / "s", body, StudioOptions(countdown=0.3, speed=4.0))
    manifest = read_manifest(tmp_path / "s" / "manifest.jsonl")
    record = next(r for r in manifest if r["event"] == "episode")
    episode = storage.read_episode(tmp_path / "s" / record["file"], get_task("navigation"))
    first_input, second_input = (get_task("navigation").from_unit(torch.tensor(v)) for v in ([0.8, -0.4], [-0.5, 0.5]))
    is_ = lambda v: (episode.label[:, 0] - v).abs().max(-1).values < 1e-6
    assert is_(first_input)[: tick - 1].all() and is_(second_input)[tick + 1 :].all()
    assert not (episode.label[:, 0] == 0).all(-1).any()  # no step of idle zeros


def test_input_acts_only_in_a_view_that_shows_it(tmp_path):
    """Finding 2: Space in Replay recorded an all-zero demonstration unseen; B could not cancel a countdown; a
    view switch during an episode was silently ignored."""
    async def body(server, studio):
        page = await Page.open(server)
        await page.until(_is("role"))
        await page.send({"type": "view", "view": "replay"})
        await page.until(_is("card", view="replay"))
        await page.send({"type": "start"})
        assert "switch to Teach" in (await page.until(_is("error")))["message"]
        await asyncio.sleep(0.5)
        assert studio.episode is None and studio.phase == "ready"
        await page.send({"type": "view", "view": "teach"})
        await page.until(_is("card", view="teach"))
        await page.send({"type": "start"})
        await page.until(_is("card", phase="countdown"))
        await page.send({"type": "discard"})  # B cancels the countdown: no episode starts
        await page.until(_is("card", phase="ready"))
        await asyncio.sleep(2.5)  # longer than the countdown was
        assert studio.episode is None
        stop = asyncio.Event()
        sticks = asyncio.ensure_future(_sticks(page, [[0.5, 0.5]], stop))
        await page.send({"type": "start"})
        await page.until(_is("episode_start"), timeout=10)
        await page.send({"type": "view", "view": "watch"})
        assert "an episode is under way" in (await page.until(_is("error")))["message"]
        assert studio.view == "teach"
        await page.send({"type": "discard"})
        assert (await page.until(_is("episode_end")))["kept"] is False
        stop.set()
        await sticks
        await page.close()
        return studio

    studio = with_server(tmp_path / "s", body, StudioOptions(countdown=2.0, speed=4.0))
    assert studio.session.demos == 0
    episodes = [r for r in read_manifest(tmp_path / "s" / "manifest.jsonl") if r["event"] == "episode"]
    assert [r["kept"] for r in episodes] == [False]  # the one episode started in Teach, discarded by B


def test_a_session_keeps_its_page_token_readable_by_its_owner_only(tmp_path):
    token = folder_token(tmp_path / "s")
    assert folder_token(tmp_path / "s") == token and len(token) >= 32
    assert stat.S_IMODE((tmp_path / "s" / TOKEN_FILE).stat().st_mode) == 0o600
    assert folder_token(tmp_path / "other") != token


@pytest.fixture
def busy_machine():
    """Both cores busy, as when a sweep runs beside the studio, until ``quiet_once(folder, n)`` sees n kept
    demonstrations in a session's manifest (the refit and score after them need no load to be compared, and
    at the workers' low priority they would take minutes under it)."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    done = threading.Event()

    def stop():
        for hog in hogs:
            hog.kill()
            hog.wait()

    def quiet_once(folder, n):
        def watch():
            while not done.is_set():
                path = folder / "manifest.jsonl"
                if path.exists() and sum(r["event"] == "episode" and r["kept"] for r in read_manifest(path)) >= n:
                    break
                time.sleep(0.1)
            stop()
        threading.Thread(target=watch, daemon=True).start()

    yield quiet_once
    done.set()
    stop()


@pytest.mark.slow
def test_at_speed_4_on_a_busy_machine_killed_and_rerun_a_simulated_person_gives_the_speed_max_session(tmp_path,
                                                                                                   busy_machine):
    """Finding 5: at real speed the simulated person raced the clock, so its demonstrations depended on the
    machine's load (and a kill and rerun differed again). Its answer to each state is now waited for at any
    speed: the real command at --speed 4 with both cores busy, killed with SIGKILL inside demonstration 2 and
    run again, gives the demonstrations and the score of one uninterrupted session at --speed max."""
    from r2bc.studio.commands import serve

    folder = tmp_path / "killed"
    cmd = [sys.executable, "-m", "r2bc.cli", "teach", "--session", str(folder), "--port", "0", "--demonstrator",
           "expert", "--reaction-delay", "0.1", "--stick-noise", "0.05", "--speed", "4", "--countdown", "0",
           "--hidden", "16", "16", "--budget", "3"]
    busy_machine(folder, 3)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 240
    while not (folder / "episodes" / "episode_00000.parquet").exists():
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(1.0)  # demonstration 2 is in flight (2.5 s long at --speed 4)
    proc.kill()
    proc.wait()
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert rerun.returncode == 0 and "resuming" in rerun.stdout, rerun.stdout + rerun.stderr

    spec = DemonstratorSpec("expert", Imperfections(reaction_delay=0.1, stick_noise=0.05))
    straight = Session(tmp_path / "straight", SessionConfig(demonstrator=spec, hidden=(16, 16)))
    asyncio.run(serve(straight, StudioOptions(countdown=0.0, speed=0.0, stop_after=3), ServerOptions(port=0)))
    killed = Session.open(folder)
    for name in ("obs", "label", "keep"):
        assert torch.equal(getattr(killed.buffer(), name), getattr(straight.buffer(), name)), name
    assert killed.scores[1]["normalized_score"] == straight.scores[1]["normalized_score"]
