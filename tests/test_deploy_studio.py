"""r2bc deploy --studio: the arena live on the studio's page, a person's takeover within the budget, replay of
the log from its poses, and the log's takeovers as a session's demonstrations."""

import asyncio
import json
import time

import numpy as np
import pytest
import torch

from r2bc.testing.extras import needs

needs("fastapi")
websockets = needs("websockets")

from r2bc.policies import DECENTRALIZED, Team, save_policy  # noqa: E402
from r2bc.robot.export import export  # noqa: E402
from r2bc.robot.links import SimLink  # noqa: E402
from r2bc.robot.page import DeploymentStudio  # noqa: E402
from r2bc.robot.runtime import load  # noqa: E402
from r2bc.storage.deployments import read_log  # noqa: E402
from r2bc.takeovers import TakeoverBudget  # noqa: E402
from r2bc.tasks import get_task, make_env, reset_episodes  # noqa: E402
from r2bc.web.server import COOKIE, PageServer  # noqa: E402
from r2bc.web.world import show_reading  # noqa: E402

NAV = get_task("robot_navigation")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("policy")
    team = Team.for_task(NAV, DECENTRALIZED, [0], (16, 16))
    save_policy(folder / "policy.pt", team, NAV, method="r2bc")
    return export(folder / "policy.pt", folder / "exported")


async def _recv_until(ws, kind, timeout=10.0, seen=None):
    end = time.monotonic() + timeout
    while True:
        msg = json.loads(await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - time.monotonic())))
        if seen is not None:
            seen.append(msg)
        if msg["type"] == kind:
            return msg


def _serve(folder, body, steps=30, budget=1, seconds=1.0):
    links = []

    def make_link(seed):
        links.append(SimLink(NAV, seed))
        return links[-1]

    async def main():
        studio = DeploymentStudio(load(folder), NAV, make_link, folder, steps, TakeoverBudget(budget, seconds),
                                  seed=4, countdown=0.0)
        server = PageServer(studio, port=0)
        await server.start()
        await studio.start()
        try:
            async with websockets.connect(server.ws_url, origin=server.origin,
                                          additional_headers={"Cookie": f"{COOKIE}={server.token}"}) as ws:
                return await body(ws, studio), links
        finally:
            await studio.close()
            await server.stop()

    return asyncio.run(main())


def test_a_person_at_the_page_takes_over_one_robot_within_the_budget(exported):
    async def body(ws, studio):
        hello = await _recv_until(ws, "hello")
        assert hello["mode"] == "deploy" and hello["interventions"] == 1
        await ws.send(json.dumps({"type": "start"}))
        start = await _recv_until(ws, "episode_start")
        seq, states = 0, []

        async def press():  # the page's 30 Hz input: robot 2 selected; RB held from 0.5 s on, stick full ahead
            nonlocal seq
            t0 = time.monotonic()
            while True:
                seq += 1
                hold = time.monotonic() - t0 > 0.5
                await ws.send(json.dumps({"type": "input", "seq": seq, "tick": 0, "sent": 0.0, "attempt":
                                          start["attempt"], "actions": [[1.0, 0.0]], "hold": hold, "robot": 1}))
                await asyncio.sleep(1 / 30)

        pressing = asyncio.create_task(press())
        end = await _recv_until(ws, "episode_end", timeout=20, seen=states)
        pressing.cancel()
        return start, [s for s in states if s["type"] == "state"], end

    (start, states, end), links = _serve(exported, body)
    assert len(start["geometry"]) == len(start["poses"]) and end["steps"] == 30
    assert [s["tick"] for s in states] == list(range(1, 31))  # every tick shown, in order
    active = [s for s in states if s["intervention"]["active"]]
    assert len(active) == 10 and {s["intervention"]["robot"] for s in active} == {1}  # 1 s of robot 2, once
    assert states[-1]["intervention"]["left"] == 0  # still held, but the budget is spent
    log_path = exported / "deployments" / "deployment_00000.parquet"
    import pandas as pd

    log = pd.read_parquet(log_path)
    taken = log[log.source == "intervention"]
    assert len(taken) == 10 and set(taken.agent) == {1} and taken.kept.all()
    forward = NAV.from_unit(torch.tensor([1.0, 0.0])).numpy()
    assert np.allclose(np.stack(taken.action.to_numpy()), forward)  # the person's stick, in the robot's units
    assert (links[0].sent[-1] == 0).all()  # zeros at the end
    # the page was shown what the link read: the logged poses, drawn the same way
    readings, meta = read_log(log_path, NAV)
    assert meta["interventions"][0]["ended"] == "its seconds ran out" and meta["supervisor"].startswith("person")
    display = make_env(NAV, 1)
    reset_episodes(display, [4])
    assert np.allclose(show_reading(display, readings[-1], 0.75), states[-1]["poses"], atol=1e-4)


def test_closing_the_page_stops_every_robot_and_the_log_says_so(exported, tmp_path):
    folder = tmp_path / "exported"
    import shutil

    shutil.copytree(exported, folder, ignore=shutil.ignore_patterns("deployments"))

    async def body(ws, studio):
        await _recv_until(ws, "hello")
        await ws.send(json.dumps({"type": "start"}))
        await _recv_until(ws, "state")
        await ws.close()
        for _ in range(200):
            if studio.last is not None:
                return studio.last
            await asyncio.sleep(0.05)
        raise AssertionError("the deployment did not stop")

    result, links = _serve(folder, body, steps=100)
    assert result.ended == "stopped: the supervisor's page was closed" and result.ticks < 100
    assert (links[0].sent[-1] == 0).all()
    _, meta = read_log(folder / "deployments" / "deployment_00000.parquet", NAV)
    assert meta["ended"] == result.ended


def test_a_deployment_replays_from_its_logged_poses(exported):
    from r2bc.web.world import replay_message

    path = sorted((exported / "deployments").glob("*.parquet"))[0]
    readings, _ = read_log(path, NAV)
    msg = replay_message(path, NAV, 0)
    assert len(msg["frames"]) == len(readings) and msg["record"]["agents"] == [1]
    robot = [i for i, g in enumerate(msg["geometry"]) if g.get("agent") == 1][0]
    assert np.allclose(msg["frames"][5][robot][:2], readings[5].pos[1] / 0.75, atol=1e-5)


def test_a_deployments_takeovers_become_a_sessions_demonstrations(exported, tmp_path):
    from r2bc.session import Session, SessionConfig

    log = sorted((exported / "deployments").glob("*.parquet"))[0]
    session = Session(tmp_path / "s", SessionConfig(task="robot_navigation", hidden=(16, 16)))
    assert int(session.buffer().keep.sum()) == 0
    entry = session.import_deployment(log)
    assert entry["kept_steps_per_robot"] == [0, 10, 0]
    buffer = session.buffer()
    assert buffer.keep.sum(dim=(0, 1, 2)).tolist() == [0, 10, 0]  # robot 2's buffer: the 10 steps taken over
    forward = NAV.from_unit(torch.tensor([1.0, 0.0]))
    assert torch.allclose(buffer.label[buffer.keep], forward.expand(10, 2))
    again = Session.open(tmp_path / "s")  # it survives a restart
    assert again.buffer().keep.sum().item() == 10
    with pytest.raises(ValueError, match="is a deployment of robot_navigation"):
        Session(tmp_path / "b", SessionConfig(task="block_pushing", hidden=(16, 16))).import_deployment(log)
