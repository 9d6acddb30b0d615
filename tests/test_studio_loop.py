"""The studio's loop without a browser or a socket: a fake clock, workers in this process, a client in this
process that answers like the simulated person's websocket client."""

import asyncio
import dataclasses
import json

import numpy as np
import pytest
import torch

from r2bc.methods import Context, get_method
from r2bc.session import Session, SessionConfig
from r2bc.storage import episodes as storage
from r2bc.storage.files import read_manifest
from r2bc.studio.studio import Studio
from r2bc.studio.timing import StudioOptions
from r2bc.tasks import make_env, reset_episodes
from r2bc.testing.extras import needs
from r2bc.testing.studio_helpers import Client, FakeClock, InlineWorker, send
from r2bc.web.protocol import BadMessage, parse

FAST = dict(hidden=(32, 32))


def _studio(folder, options, mode="round-robin", **config):
    session = Session(folder, SessionConfig(mode=mode, **{**FAST, **config}))
    return Studio(session, options, refits=InlineWorker(), evaluations=InlineWorker(), clock=FakeClock())


def _teach(studio, demonstrator, hook=None, timeout=120):
    async def main():
        client = Client(studio, demonstrator)
        client.hook = hook
        await studio.start()
        await studio.connect(1, client.send)
        await asyncio.wait_for(studio.done.wait(), timeout)
        await studio.close()
        return client

    return asyncio.run(main())


def _batched_r2bc(nav, demonstrator, demos):
    ctx = Context(nav, demonstrator, [0], budget=demos, **FAST)
    method = get_method("r2bc")
    team, state = ctx.new_team(method.team_kind), ctx.start()
    while state.demos < demos:
        state = method.advance(ctx, state, team, demos)
    return state.buffer, team


@pytest.fixture(scope="module")
def six_demos(tmp_path_factory, nav, nav_demonstrator):
    """An undisturbed session of two rounds, in real-time mode on the fake clock."""
    folder = tmp_path_factory.mktemp("s") / "plain"
    studio = _studio(folder, StudioOptions(countdown=3.0, stop_after=6))
    client = _teach(studio, nav_demonstrator)
    return folder, studio.session, client


@pytest.mark.slow
def test_a_session_is_algorithm_1_one_episode_at_a_time(six_demos, nav, nav_demonstrator):
    folder, session, client = six_demos
    assert session.demos == 6 and session.version == 2 and sorted(session.scores) == [1, 2]
    assert [ep.record["agents"] for ep in session.episodes] == [[0], [1], [2], [0], [1], [2]]
    assert [ep.record["policy_version"] for ep in session.episodes] == [0, 0, 0, 1, 1, 1]
    batched, team = _batched_r2bc(nav, nav_demonstrator, 6)
    live = session.buffer()
    assert torch.equal(live.keep, batched.keep)
    torch.testing.assert_close(live.obs[live.keep], batched.obs[batched.keep], atol=1e-5, rtol=0)
    torch.testing.assert_close(live.label[live.keep], batched.label[batched.keep], atol=1e-5, rtol=0)
    obs = torch.randn(1, 5, 3, 18)
    torch.testing.assert_close(session.team.act(obs), team.act(obs), atol=1e-5, rtol=0)
    # what the page saw: a card naming the robot, a 3-2-1 countdown, states every tick
    titles = [m["title"] for m in client.of_type("card") if m["phase"] == "ready"]
    assert "You control robot 1 (blue)" in titles and "You control robot 2 (orange)" in titles
    assert {m.get("countdown") for m in client.of_type("card") if m["phase"] == "countdown"} >= {3.0, 2.0, 1.0, 0.0}
    assert len(client.of_type("state")) >= 6 * 20


def test_the_refit_worker_reads_only_what_is_new_and_a_fresh_worker_rebuilds_the_same_buffer(six_demos):
    """The worker keeps each session's demonstrations and reads only those added since its last refit; its buffer
    is bitwise Session.buffer, grown refit by refit, and so is one rebuilt by a worker that started afresh."""
    from r2bc.studio import jobs

    folder, session, _ = six_demos
    job_at = lambda demos: dataclasses.replace(session.refit_job() or _any_job(session), demos=demos,
                                               demo_files=tuple(str(session.episode_path(i)) for i in range(demos)))
    jobs._KEPT.clear()
    read = []
    real_read = jobs.read_episode
    jobs.read_episode = lambda path, task: read.append(path.name) or real_read(path, task)
    try:
        for demos in (3, 6):
            grown = jobs.refit_buffer(job_at(demos))
            expected = session.buffer(demos)
            for name in ("obs", "label", "keep"):
                assert torch.equal(getattr(grown, name), getattr(expected, name)), (demos, name)
        assert read == [f"episode_{i:05d}.parquet" for i in range(6)]  # each file once
        jobs._KEPT.clear()  # a worker started afresh (a restarted studio)
        rebuilt = jobs.refit_buffer(job_at(6))
    finally:
        jobs.read_episode = real_read
    assert all(torch.equal(getattr(rebuilt, n), getattr(session.buffer(6), n)) for n in ("obs", "label", "keep"))


def _any_job(session):
    """A refit job of the session as if its last refit were due again (its policies are current)."""
    from r2bc.session import RefitJob

    return RefitJob(version=session.version, fit_index=session.version - 1, demos=session.demos,
                    shape=session.team.shape, seed=session.config.seed, hidden=session.config.hidden,
                    team=session.team.state_dict(), demo_files=(), extra=None, fit=session.config.fit,
                    session=str(session.folder), task=session.task.name)


def test_episode_files_are_open_parquet_with_a_versioned_description(six_demos):
    import pandas as pd

    folder = six_demos[0]
    table = pd.read_parquet(folder / "episodes" / "episode_00001.parquet")
    assert list(table.columns) == list(storage.COLUMNS) + ["delay"]  # a live episode says how late each input was
    assert (table.delay == 0).all()  # this demonstrator answers every tick's own state
    assert set(table.source) == {"demonstrator", "policy"}
    assert (table[table.kept].agent == 1).all() and (table[table.kept].source == "demonstrator").all()
    info = json.loads((folder / "meta" / "info.json").read_text())
    assert info["format"] == storage.FORMAT and info["obs_dim"] == 18 and info["r2bc_version"]
    assert info["columns"]["delay"] == storage.DELAY
    record = storage.episode_record(folder / "episodes" / "episode_00001.parquet")
    assert record["agents"] == [1] and record["round"] == 0 and record["mode"] == "round-robin"


@pytest.mark.slow
def test_discard_drops_the_episode_and_replays_the_same_agent_and_start(tmp_path, six_demos, nav_demonstrator):
    """lerobot #2164 (re-record never fired), #1372 (wrong episode count after a re-record): B in the middle of
    demonstration 1 drops it, and the same robot replays it from the same initial state."""
    discarded = {"done": False}

    async def hook(client, msg):
        if msg["type"] == "state" and client.plan["index"] == 1 and msg["tick"] == 30 and not discarded["done"]:
            discarded["done"] = True
            await send(client.studio, 1, {"type": "discard"})

    studio = _studio(tmp_path / "s", StudioOptions(countdown=0.0, stop_after=6))
    client = _teach(studio, nav_demonstrator, hook)
    manifest = read_manifest(tmp_path / "s" / "manifest.jsonl")
    episodes = [r for r in manifest if r["event"] == "episode"]
    assert [(r["index"], r["agents"], r["kept"]) for r in episodes][:3] == [(0, [0], True), (1, [1], False), (1, [1], True)]
    assert episodes[1]["seed"] == episodes[2]["seed"] and episodes[1]["steps"] == 30
    assert studio.session.demos == 6 and sorted(p.name for p in (tmp_path / "s" / "episodes").iterdir()) == \
        [f"episode_{i:05d}.parquet" for i in range(6)]
    torch.testing.assert_close(studio.session.buffer().obs, six_demos[1].buffer().obs, atol=1e-5, rtol=0)
    assert [m for m in client.of_type("episode_end") if not m["kept"]]


@pytest.mark.slow
def test_a_crash_mid_episode_resumes_at_that_episode_with_the_same_policies(tmp_path, six_demos, nav_demonstrator):
    """lerobot #564 (resume skipped the reset): the studio dies in the middle of demonstration 4; a new one on
    the same folder plays demonstration 4 again from its seeded initial state, and the session ends as an
    undisturbed one does."""
    folder = tmp_path / "s"

    async def crash(client, msg):  # the process dies: nothing after this point runs
        if msg["type"] == "state" and client.plan["index"] == 4 and msg["tick"] == 50:
            client.studio._main.cancel()

    studio = _studio(folder, StudioOptions(countdown=0.0))

    async def main():
        client = Client(studio, nav_demonstrator)
        client.hook = crash
        await studio.start()
        await studio.connect(1, client.send)
        with pytest.raises(asyncio.CancelledError):
            await studio._main

    asyncio.run(main())
    assert studio.session.demos == 4 and not (folder / "episodes" / "episode_00004.parquet").exists()
    resumed = _studio(folder, StudioOptions(countdown=0.0, stop_after=6))
    assert resumed.session.demos == 4 and resumed.session.version == 1 and resumed.plan.index == 4
    client = _teach(resumed, nav_demonstrator)
    first = client.of_type("episode_start")[0]
    assert first["plan"]["index"] == 4 and list(first["plan"]["drives"]) == [1]
    env = make_env(resumed.task, 1)
    torch.testing.assert_close(torch.tensor(first["obs"]), torch.stack(reset_episodes(env, [first["plan"]["seed"]]), 1)[0])
    torch.testing.assert_close(resumed.session.buffer().obs, six_demos[1].buffer().obs, atol=1e-5, rtol=0)
    assert resumed.session.version == 2


def test_an_episode_file_without_its_manifest_line_is_recovered(tmp_path, six_demos):
    import shutil

    folder = tmp_path / "copy"
    shutil.copytree(six_demos[0], folder)
    lines = (folder / "manifest.jsonl").read_text().splitlines()
    last_episode = max(i for i, l in enumerate(lines) if '"event": "episode"' in l)
    (folder / "manifest.jsonl").write_text("\n".join(lines[:last_episode]) + "\n" + '{"event": "refit", "vers')
    session = Session(folder, SessionConfig(**FAST))
    assert session.demos == 6
    assert any(r.get("recovered") for r in read_manifest(folder / "manifest.jsonl"))


def test_stale_input_pauses_the_episode_and_a_press_of_a_resumes_it(tmp_path, nav_demonstrator):
    events = {"paused": None}

    async def hook(client, msg):
        if msg["type"] == "state" and msg["tick"] == 20 and client.plan["index"] == 0 and events["paused"] is None:
            client.answer = False  # the gamepad is unplugged
            events["paused"] = False
        if msg["type"] == "card" and msg["phase"] == "paused" and not events["paused"]:
            events["paused"] = msg["pause_reason"]
            client.answer = True
            await send(client.studio, 1, {"type": "start"})

    studio = _studio(tmp_path / "s", StudioOptions(countdown=1.0, stop_after=1, deadman=0.3))
    _teach(studio, nav_demonstrator, hook)
    assert events["paused"].startswith("no input for 0.3 s")
    ep = studio.session.episodes[0]
    assert ep.record["steps"] == 100 or ep.record["success"]
    # the ticks without input before the pause replayed the last input: at most the deadman's 3 ticks
    assert studio.session.demos == 1


def test_watch_and_intervene_enforces_the_budget_and_logs_each_takeover(tmp_path, six_demos, nav_demonstrator):
    import shutil

    folder = tmp_path / "watch"
    shutil.copytree(six_demos[0], folder)
    studio = _studio(folder, StudioOptions(countdown=0.0), interventions=2, intervention_seconds=1.5)

    async def main():
        client = Client(studio, None, auto_start=False)
        await studio.start()
        await studio.connect(1, client.send)
        await send(studio, 1, {"type": "view", "view": "watch"})
        await send(studio, 1, {"type": "select", "robot": 2})

        async def hold(c, msg):  # the supervisor holds RB, pushing left, letting go twice (ticks 40-44, 70-74)
            if msg["type"] == "card" and msg["phase"] == "ready" and msg["plan"]["kind"] == "watch":
                await send(studio, 1, {"type": "start"})
            if msg["type"] in ("episode_start", "state"):
                tick = msg.get("tick", 0)
                await send(studio, 1, {"type": "input", "seq": 1, "tick": tick, "sent": 0.0,
                                        "attempt": msg["attempt"], "actions": [[-1.0, 0.0]],
                                        "hold": not (40 <= tick < 45 or 70 <= tick < 75)})

        client.hook = hold
        while studio.session.watched < 1:
            await asyncio.sleep(0.01)
        await studio.close()

    asyncio.run(main())
    ep = storage.read_episode(folder / "watch" / "watch_00000.parquet", studio.task)
    takeovers = ep.record["interventions"]
    # a long hold is one takeover (it ends when its seconds run out); a fresh press starts the next; the third
    # press finds the budget spent
    assert [t["robot"] for t in takeovers] == [2, 2] and all(t["seconds"] <= 1.5 + 1e-9 for t in takeovers)
    assert [(t["start_step"], t["ended"]) for t in takeovers] == [(0, "its seconds ran out"),
                                                                  (45, "its seconds ran out")]
    intervened = ep.source == storage.SOURCES.index("intervention")
    assert intervened[:, 2].sum() == 30 and not intervened[:, :2].any()
    assert (ep.action[intervened] == torch.tensor([-1.0, 0.0])).all()
    assert torch.isfinite(ep.policy_action[intervened]).all()  # what the policy would have done, logged
    assert not ep.kept.any()  # not kept unless the session asks for it
    assert studio.session.demos == 6


def test_messages_are_validated():
    msg, notes = parse('{"type": "input", "seq": 3, "tick": 1, "actions": [[2.0, -0.5]]}', 3)
    assert msg.actions == [[1.0, -0.5]] and "clamped" in notes[0]
    for text, reason in [
        ('{"type": "input", "seq": 1, "actions": [[NaN, 0]]}', "NaN is not a number JSON allows"),
        ('{"type": "input", "seq": 1, "actions": [[1e999, 0]]}', "must be finite"),
        ('{"type": "input", "seq": 1, "actions": [[0, 0], [0, 0], [0, 0], [0, 0]]}', "at most 3"),
        ('{"type": "input", "seq": -1, "actions": []}', "seq must be a whole number"),
        ('{"type": "launch"}', "unknown message type 'launch'"),
        ("[1, 2]", "a message must be a JSON object"),
        ("{not json", "not JSON"),
        ('{"type": "select", "robot": 7}', "robot must be a whole number in [0, 2]"),
        ('{"type": "input", "seq": 1, "actions": [[0, 0]], "pad": "' + "x" * 5000 + '"}', "over the 4096-byte limit"),
    ]:
        with pytest.raises(BadMessage, match=reason.replace("[", r"\[").replace("]", r"\]")):
            parse(text, 3)


@pytest.mark.slow
def test_joint_sessions_train_jbc_and_decentralized_jbc(tmp_path, nav_demonstrator, six_demos):
    """A joint session (the person drives every robot) is what JBC and Dec-JBC train on (r2bc train --demos)."""
    from r2bc.experiment.run import RunConfig, run_experiment

    folder = tmp_path / "joint"
    studio = _studio(folder, StudioOptions(countdown=0.0, stop_after=4), mode="joint")
    client = _teach(studio, nav_demonstrator)
    assert [ep.record["agents"] for ep in studio.session.episodes] == [[0, 1, 2]] * 4
    assert "You control every robot: robot 1 (blue), robot 2 (orange), robot 3 (green)" in \
        [m["title"] for m in client.of_type("card")]
    assert studio.session.buffer().keep.any(-1).sum() == studio.session.buffer().keep.sum() / 3  # all agents kept
    config = RunConfig(methods=("jbc", "dec_jbc"), budget=4, seeds=2, eval_every=2, hidden=(16, 16), session=str(folder))
    results = run_experiment(config, tmp_path / "run", progress=False)
    assert sorted(set(results.method)) == ["dec_jbc", "jbc"] and sorted(set(results.demos)) == [2, 4]
    buffers = torch.load(tmp_path / "run" / "jbc" / "state.pt", weights_only=True)["buffer"]
    torch.testing.assert_close(buffers["obs"][1], studio.session.buffer().obs[0])  # every seed, the same demos
    with pytest.raises(ValueError, match="holds round-robin demonstrations"):
        run_experiment(RunConfig(methods=("jbc",), budget=3, seeds=1, session=str(six_demos[0])), tmp_path / "x")
    with pytest.raises(ValueError, match="r2bc collect their demonstrations as they learn"):
        RunConfig(methods=("r2bc", "jbc"), budget=3, session=str(folder))
    with pytest.raises(ValueError, match="holds 4 demonstrations, budget asks for 6"):
        run_experiment(RunConfig(methods=("jbc",), budget=6, seeds=1, eval_every=6, session=str(folder)), tmp_path / "y")


def test_replay_resimulates_a_recorded_episode(six_demos, nav_demonstrator, tmp_path):
    """Replay re-runs the physics from the episode's initial state with its executed actions: the frames the
    page plays put every agent where the recorded observations say it was."""
    import shutil

    folder = tmp_path / "replay"
    shutil.copytree(six_demos[0], folder)
    studio = _studio(folder, StudioOptions(countdown=0.0))

    async def main():
        client = Client(studio, None, auto_start=False)
        await studio.connect(1, client.send)
        await send(studio, 1, {"type": "replay", "kind": "demonstration", "index": 4})
        await send(studio, 1, {"type": "replay", "kind": "demonstration", "index": 99})
        return client

    client = asyncio.run(main())
    replay = client.of_type("replay")[0]
    ep = storage.read_episode(folder / "episodes" / "episode_00004.parquet", studio.task)
    agents = [i for i, g in enumerate(replay["geometry"]) if "agent" in g]
    frames = torch.tensor(replay["frames"])[:, agents, :2]  # [T + 1, N, 2]
    torch.testing.assert_close(frames[: len(ep.obs)], ep.obs[:, :, :2], atol=1e-4, rtol=0)
    assert "no recorded demonstration episode 99" in client.of_type("error")[0]["message"]


def test_r2bc_eval_scores_a_session_as_the_studio_did(six_demos, capsys, tmp_path):
    from r2bc.cli import main

    folder, session, _ = six_demos
    assert main(["eval", str(folder)]) == 0
    out = capsys.readouterr().out
    assert f"normalized score {session.scores[2]['normalized_score']:.3f}" in out and "6 demonstrations" in out
    assert main(["eval", str(tmp_path / "nothing")]) == 2
    assert "neither a session folder nor a policy file" in capsys.readouterr().err


def test_a_late_tick_says_what_the_loop_was_doing(tmp_path):
    """R2BC_STALL_TRACE: the samples of a late tick's wait name the function that held the loop."""
    import json
    import time

    from r2bc.studio.stalls import StallTrace

    trace = StallTrace(str(tmp_path / "stalls.jsonl"))

    def a_slow_write():
        end = time.monotonic() + 0.15
        while time.monotonic() < end:
            sum(range(1000))

    deadline = time.monotonic()
    a_slow_write()
    trace.tick(5, deadline, time.monotonic())
    trace.tick(6, time.monotonic(), time.monotonic())  # on time: nothing written
    trace.close()
    (line,) = (tmp_path / "stalls.jsonl").read_text().splitlines()
    record = json.loads(line)
    assert record["tick"] == 5 and record["late_ms"] >= 150
    # the sampler needs the interpreter lock the busy loop holds, so on a loaded machine it gets few samples in
    assert sum("a_slow_write" in frame for _, stack in record["samples"] for frame in stack) >= 2
    assert StallTrace().tick(1, 0.0, 10.0) is None  # without a path it does nothing


def test_a_session_travels_as_minari_datasets_one_per_robot(six_demos, tmp_path):
    needs("minari")
    from r2bc.datasets import export_minari, load_minari, r2bc_metadata

    folder, session, _ = six_demos
    ids = export_minari(folder, tmp_path, progress=lambda line: None)
    assert ids == [f"r2bc/navigation-agent{n}-v0" for n in range(3)]
    buffer = session.buffer()
    for n, name in enumerate(ids):
        dataset = load_minari(tmp_path, name)
        meta = r2bc_metadata(dataset)
        assert meta["source"] == "session" and meta["mode"] == "round-robin" and meta["episodes"] == [n, n + 3]
        for episode, index in zip(dataset.iterate_episodes(), meta["episodes"]):
            kept = buffer.keep[0, index, :, n]
            assert np.array_equal(episode.observations[:-1], buffer.obs[0, index, :, n][kept].numpy())
            assert np.array_equal(episode.actions, buffer.label[0, index, :, n][kept].numpy())
