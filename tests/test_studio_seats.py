"""Several teachers in the studio (``r2bc teach --teachers K``): each page holds a seat, each seat drives its own
robot in the same episode, and the session is ``r2bc train --teachers K``'s schedule one live episode at a time."""

import asyncio

import pytest
import torch

from r2bc.demonstrators import DemonstratorSpec, Imperfections
from r2bc.engine import run_alone
from r2bc.methods import Context
from r2bc.session import Session, SessionConfig
from r2bc.storage.files import read_manifest
from r2bc.studio.studio import Studio
from r2bc.studio.timing import StudioOptions
from r2bc.testing.studio_helpers import Client, FakeClock, InlineWorker, send
from r2bc.turns import TeacherSchedule, seat_demonstrators

FAST = dict(hidden=(32, 32))
PEOPLE = DemonstratorSpec("expert", Imperfections(reaction_delay=0.2, stick_noise=0.1))


def _studio(folder, demonstrator=PEOPLE, **options):
    session = Session(folder, SessionConfig(teachers=2, demonstrator=demonstrator, **FAST))
    return Studio(session, StudioOptions(countdown=1.0, **options), refits=InlineWorker(),
                  evaluations=InlineWorker(), clock=FakeClock())


@pytest.fixture(scope="module")
def two_seats(tmp_path_factory, nav, nav_expert):
    """Two simulated people at two pages teach navigation's three robots for two rounds (four episodes)."""
    folder = tmp_path_factory.mktemp("seats") / "session"
    studio = _studio(folder, stop_after=4)

    async def main():
        people = seat_demonstrators(PEOPLE, nav, nav_expert, 2)
        clients = [Client(studio, person, cid=cid) for cid, person in zip((1, 2), people)]
        await studio.start()
        for client in clients:
            await studio.connect(client.cid, client.send)
        await asyncio.wait_for(studio.done.wait(), 300)
        await studio.close()
        return clients

    return folder, studio.session, asyncio.run(main())


@pytest.mark.slow
def test_two_seats_teach_as_r2bc_train_with_two_teachers(two_seats, nav, nav_expert):
    folder, session, clients = two_seats
    assert [ep.record["seats"] for ep in session.episodes] == [[0, 1], [2, -1], [0, 1], [2, -1]]
    assert [ep.record["agents"] for ep in session.episodes] == [[0, 1], [2], [0, 1], [2]]
    assert [ep.record["policy_version"] for ep in session.episodes] == [0, 0, 1, 1]  # a round is 2 episodes
    drivers = [r for r in read_manifest(folder / "manifest.jsonl") if r["event"] == "driver"]
    assert [(r["page"], r["seat"]) for r in drivers] == [(1, 0), (2, 1)]
    # each page was told its own robot; every robot's labels are its own seat's teacher's
    first_cards = [next(m for m in c.of_type("card") if m["phase"] == "ready" and m["plan"]["index"] == 0)
                   for c in clients]
    assert first_cards[0]["title"] == "You (seat 1) control robot 1 (blue)"
    assert [(x["seat"], x["agent"]) for x in first_cards[0]["seats"]] == [(0, 0), (1, 1)]  # the seat line's robots
    assert first_cards[1]["plan"]["drives"] == [1] and list(first_cards[1]["plan"]["seats"]) == [0, 1]
    second = next(m for m in clients[1].of_type("card") if m["phase"] == "ready" and m["plan"]["index"] == 1)
    assert second["plan"]["drives"] == [] and "sit this episode out" in second["title"]

    ctx = Context(nav, seat_demonstrators(PEOPLE, nav, nav_expert, 1)[0], [0], budget=6, **FAST)
    schedule, team, state = TeacherSchedule(seat_demonstrators(PEOPLE, nav, nav_expert, 2)), ctx.new_team("decentralized"), ctx.start()
    while state.demos < 6:
        state = run_alone(nav, schedule.steps(ctx, state, team, 6))
    live, batched = session.buffer(), state.buffer
    assert torch.equal(live.keep, batched.keep)
    torch.testing.assert_close(live.obs[live.keep], batched.obs[batched.keep], atol=1e-5, rtol=0)
    torch.testing.assert_close(live.label[live.keep], batched.label[batched.keep], atol=1e-5, rtol=0)


@pytest.mark.slow
def test_an_episode_waits_for_every_seat_and_a_seat_that_goes_silent_pauses_it(tmp_path, nav, nav_expert):
    studio = _studio(tmp_path / "s", DemonstratorSpec("person"), speed=1.0)  # people: a deadman each
    people = seat_demonstrators(PEOPLE, nav, nav_expert, 2)

    async def main():
        one, two = Client(studio, people[0], cid=1), Client(studio, people[1], cid=2, auto_start=False)
        await studio.start()
        await studio.connect(1, one.send)
        await studio.connect(2, two.send)
        for _ in range(50):
            await asyncio.sleep(0)
        assert studio.phase == "ready" and studio.ready == {0}  # seat 2 has not pressed A: no countdown
        card = one.of_type("card")[-1]
        assert [(s["seat"], s["agent"], s["ready"]) for s in card["seats"]] == [(0, 0, True), (1, 1, False)]
        await send(studio, 2, {"type": "start"})
        while studio.episode is None or studio.episode.t < 5:
            await asyncio.sleep(0)
        two.answer = False  # seat 2's page stops sending: its deadman pauses the episode for both
        while studio.phase != "paused":
            await asyncio.sleep(0)
        reason = studio.pause_reason
        await studio.close()
        return reason

    reason = asyncio.run(asyncio.wait_for(main(), 120))
    assert reason.startswith("no input from seat 2")


@pytest.mark.slow
def test_the_uncertainty_rule_chooses_in_a_session_as_r2bc_train_does(tmp_path, nav, nav_expert):
    """``r2bc teach --turns uncertainty``: each robot is chosen once its refit is in, as the batched rule
    chooses (r2bc.turns.NeedSchedule), and the card shows every robot's need with the chosen one."""
    from r2bc.demonstrators import ExpertDemonstrator
    from r2bc.turns import NeedSchedule

    session = Session(tmp_path / "s", SessionConfig(turns="uncertainty", demonstrator=DemonstratorSpec("expert"), **FAST))
    studio = Studio(session, StudioOptions(countdown=0.0, speed=0.0, stop_after=6), refits=InlineWorker(),
                    evaluations=InlineWorker(), clock=FakeClock())

    async def main():
        client = Client(studio, ExpertDemonstrator(nav_expert))
        await studio.start()
        await studio.connect(1, client.send)
        await asyncio.wait_for(studio.done.wait(), 300)
        await studio.close()
        return client

    client = asyncio.run(main())
    ctx = Context(nav, ExpertDemonstrator(nav_expert), [0], budget=6, turns="uncertainty", **FAST)
    team, state = ctx.new_team("decentralized"), ctx.start()
    while state.demos < 6:
        state = run_alone(nav, NeedSchedule(ctx, "uncertainty").steps(ctx, state, team, 6))
    batched = state.buffer.keep.any(2)[0].float().argmax(-1).tolist()
    assert [ep.record["agents"][0] for ep in session.episodes] == batched and len(state.turns["log"]) == 3
    for ep, choice in zip(session.episodes[3:], state.turns["log"]):  # the needs it chose by, recorded with each episode
        torch.testing.assert_close(torch.tensor(ep.record["need"]), torch.tensor(choice["need"][0]), atol=1e-4, rtol=1e-3)
    cards = [m for m in client.of_type("card") if m["phase"] == "ready" and m["plan"]["index"] >= 3]
    assert cards and all(len(c["plan"]["need"]) == 3 and "least sure of" in c["title"] for c in cards)
    resumed = Session.open(tmp_path / "s")  # the ensemble comes back with its policies
    obs = torch.randn(3, 5, 3, 18)
    assert resumed.version == session.version and torch.equal(resumed.ensemble.act(obs), session.ensemble.act(obs))
