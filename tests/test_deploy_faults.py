"""Deployment that fails safe: each fault a lab produces, injected from outside (a fake rosbridge server that
misbehaves, signals to the deploy process, a stopped server process), measured from the server's side — every
robot at zero within 0.7 s of the fault being detectable (0.5 s staleness + one control period + the link's own
latency), no Twist NaN or beyond the profile, a log every time."""

import signal

import pytest

pytest.importorskip("websockets")

import deploy_faults as faults  # noqa: E402
from r2bc.robot.runtime import load  # noqa: E402
from r2bc.tasks.robots.profiles import HERO  # noqa: E402

NAV = faults.NAV


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return faults.hard_driving_export(tmp_path_factory.mktemp("policy"))


@pytest.fixture(scope="module")
def controller(exported):
    return load(exported)


def within_the_profile(m):
    assert m.finite and m.max_v <= HERO.max_linear + 1e-9 and m.max_w <= HERO.max_angular + 1e-9, m
    assert m.log, f"{m.fault}: no log"


@pytest.mark.parametrize("scenario", [faults.poses_stop, faults.frozen_tracker])
def test_stale_poses_stop_every_robot_within_a_period_of_being_detectable(controller, scenario):
    m = scenario(controller)  # detectable: the last real pose 0.5 s old
    within_the_profile(m)
    assert 0 <= m.to_zero <= faults.LIMIT - faults.STALE, (m.fault, m.to_zero)  # the tick after: one period
    assert m.did.startswith("the run's steps are done"), m.did


def test_poses_whose_stamps_are_two_seconds_old_stop_every_robot(controller):
    m = faults.stamps_two_seconds_old(controller)  # detectable: the first such pose arrives
    within_the_profile(m)
    assert 0 <= m.to_zero <= faults.LIMIT, m.to_zero  # the newest trustworthy pose goes stale meanwhile
    assert m.notes["health"]["refused"].get("older than the newest pose", 0) > 0


def test_a_lag_there_from_the_first_pose_is_refused_when_the_clocks_are_synchronised(controller):
    from r2bc.robot.rosbridge import LinkError, RosbridgeLink

    fake, goals = faults.server(stamp_lag=2.0)
    try:
        with pytest.raises(LinkError, match=r"older by their stamps than 0.5 s"):
            RosbridgeLink(fake.url, faults.IDS, HERO, goals=goals, clock_offset=0.0).wait_for_poses(2.0)
        estimated = RosbridgeLink(fake.url, faults.IDS, HERO, goals=goals)
        estimated.wait_for_poses(2.0)  # an estimated offset cannot tell this lag from the clocks' offset, and says so
        assert "2.0" in estimated.clock_note() and "behind" in estimated.clock_note() and "--clock-offset 0" in estimated.clock_note()
        estimated.close()
    finally:
        fake.close()
    assert not fake.twists() or all(not got for got in fake.twists().values())


def test_poses_that_come_back_resume_the_robots(controller):
    def inject(t, fake, marks):
        fake.pause_poses = 10 <= t < 20
    m = faults.in_process(controller, "poses stop, then resume", inject, ticks=45)
    moving_late = [sum(1 for when, v, w in got[35:] if (v, w) != (0.0, 0.0)) for got in m.notes["twists"].values()]
    assert all(n > 0 for n in moving_late), moving_late


def test_the_connection_dropping_sends_zeros_over_a_new_one(controller):
    m = faults.link_drops(controller)
    within_the_profile(m)
    assert m.did.startswith("LinkLost") and m.to_zero <= faults.LIMIT, (m.did, m.to_zero)


def test_a_server_gone_is_reported_and_the_firmware_timeout_named(controller):
    m = faults.server_gone(controller)
    within_the_profile(m)
    assert m.did.startswith("LinkLost"), m.did


def test_a_server_that_stops_answering_is_reported_within_a_second(controller):
    m = faults.server_frozen(controller)
    within_the_profile(m)
    assert "LinkLost" in m.did and m.notes["reported_after"] <= 1.2, m.did
    assert "firmware" in m.did  # the zeros could not be confirmed: the message says what is left
    assert m.notes["moving_twists_after_freeze"] * NAV.dt <= faults.LIMIT, m.notes


@pytest.mark.parametrize("signals", [[signal.SIGTERM], [signal.SIGHUP], [signal.SIGINT, signal.SIGINT]],
                         ids=["SIGTERM", "SIGHUP", "two SIGINTs 50 ms apart"])
def test_signals_stop_every_robot_and_write_the_log(exported, signals):
    m = faults.signalled(exported, signals, "+".join(s.name for s in signals))
    within_the_profile(m)
    assert m.to_zero <= NAV.dt, (m.to_zero, m.notes["stderr"])
    assert m.notes["returncode"] == 128 + signals[0].value, m.notes["stderr"]
    assert "zeros and the link confirmed them" in m.notes["stderr"], m.notes["stderr"]
    assert "Traceback" not in m.notes["stderr"] and "resume" not in m.notes["stderr"]


def test_bunched_noisy_poses_never_show_the_policy_more_than_the_robot_can_do(controller):
    m = faults.bunched_noisy_poses(controller)
    within_the_profile(m)
    assert m.notes["max_seen_speed"] <= HERO.firmware_max_linear + 1e-9
    assert m.notes["unstamped"] <= HERO.firmware_max_linear + 1e-9


def test_malformed_messages_are_counted_and_never_stop_the_reader(controller):
    m = faults.malformed_messages(controller)
    within_the_profile(m)
    health = m.notes["health"]
    assert m.did.startswith("the run's steps are done"), m.did
    assert sum(health["refused"].values()) >= m.notes["sent"] - 1, health  # the status message is not refused
    assert health["statuses"] and "no such topic" in health["statuses"][0]["msg"]
    assert any("farther than" in k for k in health["refused"]), health
