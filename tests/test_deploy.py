"""Deployment: the safety filter, the sim link, and the rosbridge link against a fake rosbridge server."""

import time

import numpy as np
import pytest
from r2bc.testing.extras import needs

from r2bc.policies import DECENTRALIZED, Team, save_policy
from r2bc.robot.deploy import Supervisor, deploy
from r2bc.robot.export import export
from r2bc.robot.links import LinkLost, Perturbations, SimLink
from r2bc.robot.rosbridge import RosbridgeLink
from r2bc.robot.runtime import load
from r2bc.robot.safety import SafetyFilter
from r2bc.takeovers import TakeoverBudget
from r2bc.tasks import get_task
from r2bc.tasks.robots.profiles import HERO

needs("websockets")
from r2bc.testing.fake_rosbridge import FakeRosbridge  # noqa: E402

NAV = get_task("robot_navigation")
IDS = ["1", "2", "3"]


@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    from r2bc.testing.deploy_faults import hard_driving_export

    return load(hard_driving_export(tmp_path_factory.mktemp("policy")))


def test_the_safety_filter_clips_limits_acceleration_and_stops_on_stale_poses():
    f = SafetyFilter(HERO, 3, 0.1)
    fresh = np.zeros(3)
    out = f.filter(np.array([[1.0, 10.0], [-1.0, -10.0], [np.nan, 0.0]]), fresh)
    assert np.allclose(out[:2], [[0.05, 0.8], [-0.05, -0.8]])  # acceleration limit: 0.5 m/s^2, 8 rad/s^2 x 0.1 s
    assert out[2].tolist() == [0.0, 0.0] and "non-finite command set to zero" in f.reasons
    for _ in range(10):
        out = f.filter(np.array([[1.0, 10.0]] * 3), fresh)
    assert np.allclose(out, [[0.15, 2.0]] * 3)  # the profile's limits, never more
    out = f.filter(np.array([[0.1, 1.0]] * 3), np.array([0.0, 0.7, 0.0]))
    assert (out == 0).all() and "robot 1: pose 0.70 s old" in f.reasons[0] and "every robot stopped" in f.reasons
    out = f.filter(np.array([[0.1, 1.0]] * 3), fresh, frozen=np.array([False, False, True]))
    assert (out == 0).all() and "robot 2: the tracker froze" in f.reasons[0]


def test_a_simulated_deployment_logs_every_tick_and_the_supervisor_keeps_its_budget(controller, tmp_path):
    import pandas as pd

    link = SimLink(NAV, seed=3, perturbations=Perturbations(actuation_noise=0.1, actuation_lag=1, tracking_noise=0.005,
                                                             dropped_frames=0.1, seed=1))
    drive = lambda obs: np.tile([[0.2, 0.0]], (3, 1)).astype(np.float32)  # full ahead
    supervisor = Supervisor(TakeoverBudget(2, 1.0), drive=drive, stuck_below=10.0)  # everyone looks stuck
    result = deploy(controller, link, NAV, 80, supervisor, log=tmp_path / "deploy.parquet")
    assert result.ticks == 80 and len(result.takeovers) == 2
    assert all(i["end_step"] - i["start_step"] == 10 for i in result.takeovers)  # 1 s each
    log = pd.read_parquet(tmp_path / "deploy.parquet")
    assert len(log) == 80 * 3 and (log.source == "intervention").sum() == 20 and log.kept.sum() == 20
    commands = np.stack(log.command.to_numpy())
    assert (np.abs(commands[:, 0]) <= HERO.max_linear + 1e-9).all() and (np.abs(commands[:, 1]) <= HERO.max_angular + 1e-9).all()
    assert (link.sent[-1] == 0).all()  # stopped at the end
    assert np.isfinite(result.returns)


def _rosbridge(controller, faults, ticks=30):
    sim = SimLink(NAV, seed=5)
    server = FakeRosbridge(sim, HERO, IDS)
    goals = sim.read().goals
    link = RosbridgeLink(server.url, IDS, HERO, goals=goals, throttle_ms=0)
    link.wait_for_poses(5.0)
    start = time.monotonic()
    error = None
    try:
        deploy(controller, link, NAV, ticks, realtime=True, on_tick=lambda tick: faults(tick.tick, server, link))
    except BaseException as exc:  # noqa: B902 - the test inspects what ended the run
        error = exc
    time.sleep(0.3)
    twists = server.twists(since=start)
    server.close()
    link.close()
    return twists, error


def test_rosbridge_one_twist_per_robot_per_period_within_limits_and_zeros_at_the_end(controller):
    twists, error = _rosbridge(controller, lambda t, s, l: None, ticks=30)
    assert error is None
    for topic, got in twists.items():
        assert topic.startswith("/hero_") and topic.endswith("/velocity_controller/cmd_vel")
        assert len(got) == 31  # 30 periods, then the stop
        gaps = np.diff([g[0] for g in got[:30]])
        assert 0.07 < np.median(gaps) < 0.13
        assert all(abs(v) <= HERO.max_linear + 1e-9 and abs(w) <= HERO.max_angular + 1e-9 for _, v, w in got)
        assert got[-1][1:] == (0.0, 0.0)


class Boom(RuntimeError):
    pass


def test_rosbridge_zeros_on_an_exception(controller):
    def fault(t, server, link):
        if t == 10:
            raise Boom("a bug in the loop")

    twists, error = _rosbridge(controller, fault)
    assert isinstance(error, Boom)
    for got in twists.values():
        assert len(got) == 12 and got[-1][1:] == (0.0, 0.0)


def test_rosbridge_zeros_on_ctrl_c(controller):
    def fault(t, server, link):
        if t == 8:
            raise KeyboardInterrupt

    twists, error = _rosbridge(controller, fault)
    assert isinstance(error, KeyboardInterrupt)
    assert all(got[-1][1:] == (0.0, 0.0) for got in twists.values())


def test_rosbridge_zeros_when_poses_go_stale(controller):
    def fault(t, server, link):
        if t == 5:
            server.pause_poses = True

    twists, error = _rosbridge(controller, fault, ticks=25)
    assert error is None
    for got in twists.values():
        assert all((v, w) == (0.0, 0.0) for _, v, w in got[14:])  # 0.5 s after the last pose: stopped


def test_rosbridge_zeros_after_the_link_drops(controller):
    def fault(t, server, link):
        if t == 10:
            server.drop()
            time.sleep(0.2)

    twists, error = _rosbridge(controller, fault)
    assert isinstance(error, LinkLost)
    for got in twists.values():
        assert got[-1][1:] == (0.0, 0.0)  # sent again over a new connection once the server answered
        assert len(got) <= 13


def test_the_supervisor_takes_over_the_pusher_that_is_not_pushing():
    from r2bc.tasks.robots.observe import Reading

    def reading(t):  # robot 0 spins far from the box; robots 1 and 2 push the box toward the goal
        box = np.array([0.1 * t, 0.0])
        pos = np.array([[-0.8, 0.8], box + [-0.12, 0.02], box + [-0.12, -0.02]])
        return Reading(pos=pos, rot=np.full(3, 0.5 * t), vel=np.zeros((3, 2)), ages=np.zeros(3), box_pos=box,
                       box_rot=0.0, box_vel=np.zeros(2), goal=np.array([1.0, 0.0]))

    supervisor = Supervisor(TakeoverBudget(1, 3.0), window=3.0)
    history = [reading(t * 0.1) for t in range(31)]
    assert supervisor.decide(31, 0.1, history) == 0


@pytest.mark.slow
def test_a_deployment_through_the_sim_link_replays_the_evaluation_episode(tmp_path):
    """No perturbations, a policy within the robots' limits: deploying through the sim link (tracked poses ->
    velocity estimator -> observation builder -> numpy runtime -> safety filter -> link) gives about the return
    that r2bc's batched evaluation gives on the same episode. About, not exactly: the link delivers poses only,
    and the velocities are estimated from them as from a real tracker (filtered finite differences, not the
    simulator's own)."""
    from r2bc.evaluate import eval_seeds, evaluate

    team = Team.for_task(NAV, DECENTRALIZED, [0], (16, 16))
    save_policy(tmp_path / "policy.pt", team, NAV, method="r2bc")
    plain = load(export(tmp_path / "policy.pt", tmp_path / "exported"))
    ours = evaluate(NAV, team.act).returns[0, :2]
    deployed = [deploy(plain, SimLink(NAV, int(seed)), NAV, NAV.horizon).returns for seed in eval_seeds()[:2]]
    assert np.allclose(deployed, ours.numpy(), rtol=0.02, atol=1e-4)
    assert not np.allclose(deployed, ours.numpy(), rtol=1e-5, atol=0)  # the velocities are estimated indeed


def test_a_profile_may_stop_only_the_robot_whose_pose_is_stale():
    from dataclasses import replace

    f = SafetyFilter(replace(HERO, stale_stops_every_robot=False), 3, 0.1)
    for _ in range(5):
        out = f.filter(np.array([[0.1, 1.0]] * 3), np.array([0.0, 0.9, 0.0]))
    assert (out[1] == 0).all() and (out[[0, 2]] != 0).all() and "those robots stopped" in f.reasons


def test_the_estimator_reads_stamps_not_arrivals_and_bounds_what_it_reports():
    from r2bc.robot.tracking import Tracking

    t = Tracking(["a"], HERO, clock_offset=100.0)
    for k in range(20):  # 0.1 m/s along x, stamped every 0.1 s on a clock 100 s behind ours, 10 ms of latency;
        stamp = 0.1 * k  # each even pose held back and sent 2 ms before the next (a bunch)
        arrival = 100.0 + 0.01 + (0.1 * (k + 1) if k % 2 == 0 else 0.1 * k + 0.002)
        assert t.pose("a", [0.01 * k, 0.0], 0.0, stamp, arrival) is None
    reading = t.reading(["a"], now=100.0 + 1.9 + 0.012)
    assert t.clock_check() == pytest.approx(100.012) and reading.ages[0] == pytest.approx(0.012)
    assert np.allclose(reading.vel[0], [0.1, 0.0], atol=1e-3)  # from the stamps: the bunching changes nothing
    t.pose("a", [0.24, 0.0], 0.0, 2.0, 102.02)  # 5 cm in 0.1 s (0.5 m/s, within tracker noise of possible):
    assert np.hypot(*t.reading(["a"], now=102.02).vel[0]) <= 0.2 + 1e-12  # reported at the robot's limit at most
    assert t.pose("a", [0.0, 0.0], 0.0, 1.0, 102.03) == "older than the newest pose"
    assert t.pose("a", [1e300, 0.0], 0.0, 3.0, 102.04).startswith("farther than")
    assert t.reading(["a"], now=102.62).ages[0] > 0.5  # no new pose: it ages on our clock


def test_a_pose_that_stops_changing_while_the_robot_is_told_to_move_is_frozen():
    from r2bc.robot.tracking import Tracking

    t = Tracking(["a"], HERO)
    t.pose("a", [0.0, 0.0], 0.0, 0.0, 0.0)
    for k in range(1, 12):  # the same pose, new stamps, while commanded 0.1 m/s
        t.commanded(["a"], np.array([[0.1, 0.0]]), 0.1 * k - 0.05)
        t.pose("a", [0.0, 0.0], 0.0, 0.1 * k, 0.1 * k)
        frozen = t.reading(["a"], now=0.1 * k).frozen[0]
        assert frozen == (0.1 * k - 0.05 >= t.settings.frozen_after + 1e-9), k
    t.commanded(["a"], np.zeros((1, 2)), 1.2)  # stopped because of it: still frozen until the pose changes
    assert t.reading(["a"], now=1.2).frozen[0]
    t.pose("a", [0.001, 0.0], 0.0, 1.3, 1.3)
    assert not t.reading(["a"], now=1.3).frozen[0]


def test_poses_the_robot_cannot_have_driven_to_are_refused_and_a_run_of_them_makes_it_implausible():
    from r2bc.robot.tracking import Tracking

    t = Tracking(["a"], HERO)
    ghost = np.array([0.39, 0.0])  # another robot's marker under this id, 0.39 m away
    for k in range(6):  # the robot at 0.01 m/s along x; every period the ghost's pose 5 ms after the robot's
        assert t.pose("a", [0.001 * k, 0.0], 0.0, 0.1 * k, 0.1 * k) is None
        assert t.pose("a", ghost, 1.0, 0.1 * k + 0.005, 0.1 * k + 0.005) == "a jump the robot cannot drive"
        assert t.reading(["a"], now=0.1 * k + 0.01).implausible[0] == (k >= 2), k
    assert t.refused["a jump the robot cannot drive"] == 6
    assert t.pose("a", ghost + [0.001, 0.0], 1.0, 0.7, 0.7) is None  # after a run of jumps: a new anchor
    for k in range(8, 30):  # carried by hand there, say: it drives on from it, found again a window later
        assert t.pose("a", ghost + [0.001 * k, 0.0], 1.0, 0.1 * k, 0.1 * k) is None
    assert not t.reading(["a"], now=2.9).implausible[0]
    assert t.pose("a", ghost + [0.029, 0.0], 1.0 + 2.5, 3.0, 3.0) == "a jump the robot cannot drive"  # 2.5 rad


def test_the_clocks_are_judged_against_what_is_stated_and_future_stamps_refused():
    from r2bc.robot.tracking import ClockError, Tracking

    def first_second(offset, stated=0.0, delay=0.01):
        t = Tracking(["a"], HERO, clock_offset=stated)
        for k in range(10):
            t.pose("a", [0.0, 0.0], 0.0, 1000.0 + 0.1 * k - offset, 1000.0 + 0.1 * k + delay)
        return t

    assert first_second(0.0).clock_check() == pytest.approx(0.01)
    for offset, stated in ((2.0, 0.0), (-5.0, 0.0), (-5.0, -4.8), (2.0, 2.15)):
        with pytest.raises(ClockError, match=r"Synchronise the clocks .* --clock-offset"):
            first_second(offset, stated).clock_check()
    t = first_second(-5.0, stated=-5.0)  # a tracker 5 s ahead, stated: it drives
    assert t.clock_check() == pytest.approx(-4.99) and t.age("a", 1000.91) == pytest.approx(0.01)
    t.pose("a", [0.0, 0.0], 0.0, 1006.0, 1001.0 - 0.5)  # stamped 0.5 s ahead of our clock: refused, never age 0
    assert t.refused["stamped more than 0.1 s ahead of our clock"] == 1
    for k in range(30):  # then a lag of 2 s: it is a lag, however long it lasts
        assert t.pose("a", [0.0, 0.0], 0.0, 1008.0 + 0.1 * k - 2.0, 1003.0 + 0.1 * k) is None
        assert t.age("a", 1003.0 + 0.1 * k) >= 1.9
