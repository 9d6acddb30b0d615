"""The studio's server over real sockets: security, bad messages, Algorithm 1 through the websocket, kill -9."""

import asyncio
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from r2bc.testing.extras import needs
import torch

needs("fastapi")
httpx = needs("httpx")
websockets = needs("websockets")

from r2bc.testing.studio_helpers import with_server  # noqa: E402

from r2bc.demonstrators import DemonstratorSpec  # noqa: E402
from r2bc.options import ServerOptions  # noqa: E402
from r2bc.session import Session, SessionConfig
from r2bc.storage.files import read_manifest  # noqa: E402
from r2bc.studio.timing import StudioOptions  # noqa: E402
from r2bc.web.server import COOKIE  # noqa: E402


async def _recv_until(ws, kind, timeout=10):
    end = time.monotonic() + timeout
    while True:
        msg = json.loads(await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - time.monotonic())))
        if msg["type"] == kind:
            return msg


def test_the_page_needs_the_token_and_the_websocket_needs_origin_and_token(tmp_path):
    async def body(server, studio):
        base = server.origin
        async with httpx.AsyncClient() as http:
            assert (await http.get(base + "/")).status_code == 403
            assert (await http.get(base + "/?token=wrong")).status_code == 403
            got = await http.get(f"{base}/?token={server.token}")
            assert got.status_code == 303 and got.headers["location"] == "/"
            cookie = got.headers["set-cookie"].lower()
            assert "httponly" in cookie and "samesite=strict" in cookie
        async with httpx.AsyncClient(cookies={COOKIE: server.token}) as authed:
            page = await authed.get(base + "/")
            assert page.status_code == 200 and "r2bc studio" in page.text
            rebound = await authed.get(base + "/", headers={"host": "evil.example:80"})
            assert rebound.status_code == 403  # DNS rebinding: a foreign Host is refused even with the cookie
        refused = []
        for origin, headers in [(server.origin, {}),  # no token
                                ("http://evil.example", {"Cookie": f"{COOKIE}={server.token}"}),  # foreign page
                                (server.origin, {"Cookie": f"{COOKIE}=guess"})]:
            with pytest.raises(websockets.InvalidStatus) as err:
                async with websockets.connect(server.ws_url, origin=origin, additional_headers=headers):
                    pass
            refused.append(err.value.response.status_code)
        assert refused == [403, 403, 403]
        async with websockets.connect(server.ws_url, origin=server.origin,
                                      additional_headers={"Cookie": f"{COOKIE}={server.token}"}) as ws:
            hello = await _recv_until(ws, "hello")
            assert hello["task"] == "navigation" and hello["n_agents"] == 3

    with_server(tmp_path / "s", body)


def test_bad_messages_are_refused_and_the_server_goes_on(tmp_path):
    async def body(server, studio):
        headers = {"Cookie": f"{COOKIE}={server.token}"}
        async with websockets.connect(server.ws_url, origin=server.origin, additional_headers=headers) as ws:
            for bad, reason in [("{not json", "not JSON"), ('{"type": "teleport"}', "unknown message type"),
                                ('{"type": "input", "seq": 1, "actions": [[NaN, 0.0]]}', "NaN"),
                                ('{"type": "input", "seq": 1, "actions": [[0, 0]], "x": "' + "y" * 5000 + '"}',
                                 "over the 4096-byte limit"),
                                (b"\x00\x01binary", "binary messages are not accepted"),
                                ('{"type": "select", "robot": 99}', "robot must be")]:
                await ws.send(bad)
                err = await _recv_until(ws, "error")
                assert err["message"].startswith("refused:") and reason in err["message"], (bad, err)
            await ws.send('{"type": "ping"}')
            assert (await _recv_until(ws, "pong"))["type"] == "pong"
        # a message past the transport's size cap closes that socket only; the next page connects fine
        async with websockets.connect(server.ws_url, origin=server.origin, additional_headers=headers,
                                      max_size=None) as ws:
            await _recv_until(ws, "hello")
            await ws.send("x" * 200_000)
            with pytest.raises(websockets.ConnectionClosed):
                for _ in range(50):
                    await asyncio.wait_for(ws.recv(), timeout=5)
        async with websockets.connect(server.ws_url, origin=server.origin, additional_headers=headers) as ws:
            await ws.send('{"type": "ping"}')
            assert (await _recv_until(ws, "pong"))["type"] == "pong"
        return studio

    studio = with_server(tmp_path / "s", body)
    assert studio.session.demos == 0
    assert not [r for r in read_manifest(tmp_path / "s" / "manifest.jsonl") if r["event"] == "episode"]


def _assert_same_demonstrations(session, run_folder):
    """The session's buffers are, bitwise, those of the run folder's R2BC."""
    from r2bc.buffer import Buffers

    trained = Buffers.from_state_dict(torch.load(run_folder / "r2bc" / "state.pt", weights_only=True)["buffer"])
    taught = session.buffer()
    assert torch.equal(taught.keep, trained.keep)
    assert torch.equal(taught.obs[trained.keep], trained.obs[trained.keep])
    assert torch.equal(taught.label[trained.keep], trained.label[trained.keep])


@pytest.mark.slow
def test_a_session_taught_through_the_websocket_is_r2bc_train(tmp_path, nav):
    """The simulated person without imperfections, navigation, seed 0, 24 demonstrations, through the page's
    own messages, gives the demonstrations and the score of r2bc train --method r2bc --budget 24 --seeds 1:
    bitwise (JSON carries float32 values exactly; R2BC's batched rollout acts one episode at a time)."""
    from r2bc.experiment.run import RunConfig, run_experiment
    from r2bc.studio.commands import serve

    session = Session(tmp_path / "session", SessionConfig(demonstrator=DemonstratorSpec("expert")))
    asyncio.run(serve(session, StudioOptions(countdown=0.0, speed=0.0, stop_after=24), ServerOptions(port=0)))
    results = run_experiment(RunConfig(task="navigation", methods=("r2bc",), budget=24, seeds=1, eval_every=24),
                             tmp_path / "run", progress=False)
    _assert_same_demonstrations(session, tmp_path / "run")
    score = session.scores[session.version]
    assert session.version == 8 and score["demos"] == 24
    assert abs(score["normalized_score"] - results.normalized_score.iloc[-1]) < 1e-6


def _start_teach(folder, *extra):
    cmd = [sys.executable, "-m", "r2bc.cli", "teach", "--session", str(folder), "--port", "0",
           "--demonstrator", "expert", "--speed", "5", "--countdown", "0", "--hidden", "16", "16", *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    return proc


@pytest.mark.slow
def test_kill_9_mid_episode_loses_only_that_episode(tmp_path, nav):
    """The real command, killed with SIGKILL in the middle of demonstration 2, then started again: it resumes
    at demonstration 2 from its initial state, and the files written before the kill are intact."""
    from r2bc.storage import episodes as storage
    from r2bc.tasks import make_env, reset_episodes

    folder = tmp_path / "session"
    proc = _start_teach(folder, "--budget", "4")
    episodes = folder / "episodes"
    deadline = time.monotonic() + 240
    while not (episodes / "episode_00001.parquet").exists():
        assert proc.poll() is None, proc.stdout.read()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(1.0)  # demonstration 2 is in flight (2 s long at --speed 5)
    before = {p.name: p.read_bytes() for p in episodes.iterdir()}
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert sorted(before) == ["episode_00000.parquet", "episode_00001.parquet"]
    proc = _start_teach(folder, "--budget", "4")
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, out
    assert "resuming" in out and "4 demonstrations" in out
    for name, data in before.items():
        assert (episodes / name).read_bytes() == data  # untouched
    manifest = read_manifest(folder / "manifest.jsonl")
    kept = [r for r in manifest if r["event"] == "episode" and r["kept"]]
    assert [(r["index"], r["agents"]) for r in kept] == [(0, [0]), (1, [1]), (2, [2]), (3, [0])]
    env = make_env(nav, 1)
    for r in kept:  # every episode starts from its own seeded initial state (no skipped reset)
        ep = storage.read_episode(folder / r["file"], nav)
        torch.testing.assert_close(ep.obs[0], torch.stack(reset_episodes(env, [r["seed"]]), 1)[0])
    assert not list(folder.rglob("*.tmp"))


@pytest.mark.slow
def test_a_simulated_person_gives_the_same_demonstrations_live_and_batched(tmp_path):
    """With a reaction delay and stick noise, the simulated person teaching through the websocket and the same
    simulated person in r2bc train's batched rollout give the same demonstrations."""
    from r2bc.demonstrators import Imperfections
    from r2bc.experiment.run import RunConfig, run_experiment
    from r2bc.studio.commands import serve

    spec = DemonstratorSpec("expert", Imperfections(reaction_delay=0.25, stick_noise=0.1))
    session = Session(tmp_path / "session", SessionConfig(demonstrator=spec, hidden=(16, 16)))
    asyncio.run(serve(session, StudioOptions(countdown=0.0, speed=0.0, stop_after=6), ServerOptions(port=0)))
    run_experiment(RunConfig(methods=("r2bc",), budget=6, seeds=1, eval_every=6, hidden=(16, 16), demonstrator=spec),
                   tmp_path / "run", progress=False)
    _assert_same_demonstrations(session, tmp_path / "run")
    record = session.episodes[0].record
    assert record["demonstrator"] == "simulated person (expert)"


@pytest.mark.slow
def test_the_studio_teaches_robots_with_forward_turn_sticks(tmp_path):
    """On a differential-drive task the page sends sticks in the unit box and the server scales them to the
    robot's velocities: the simulated person through the websocket still gives r2bc train's demonstrations."""
    from r2bc.experiment.run import RunConfig, run_experiment
    from r2bc.studio.commands import serve

    session = Session(tmp_path / "session", SessionConfig(task="robot_navigation", demonstrator=DemonstratorSpec("expert"),
                                                          hidden=(16, 16)))
    asyncio.run(serve(session, StudioOptions(countdown=0.0, speed=0.0, stop_after=3), ServerOptions(port=0)))
    run_experiment(RunConfig(task="robot_navigation", methods=("r2bc",), budget=3, seeds=1, eval_every=3,
                             hidden=(16, 16)), tmp_path / "run", progress=False)
    from r2bc.buffer import Buffers

    trained = Buffers.from_state_dict(torch.load(tmp_path / "run" / "r2bc" / "state.pt", weights_only=True)["buffer"])
    taught = session.buffer()
    assert torch.equal(taught.keep, trained.keep)
    # the unit-box round trip (x / half * half) may move a velocity by one float32 step
    torch.testing.assert_close(taught.label[trained.keep], trained.label[trained.keep], atol=1e-6, rtol=0)
    torch.testing.assert_close(taught.obs[trained.keep], trained.obs[trained.keep], atol=1e-4, rtol=0)
