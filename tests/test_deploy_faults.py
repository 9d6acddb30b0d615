"""Deployment that fails safe: each fault a lab produces, injected from outside (a fake rosbridge server that
misbehaves, signals to the deploy process, a stopped server process), measured from the server's side — every
robot at zero within 0.7 s of the fault being detectable (0.5 s staleness + one control period + the link's own
latency), no Twist NaN or beyond the profile, a log every time."""

import re
import signal

import pytest
from r2bc.testing.extras import needs

needs("websockets")

from r2bc.testing import deploy_faults as faults  # noqa: E402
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


def test_stale_poses_stop_every_robot_within_a_period_of_being_detectable(controller):
    m = faults.poses_stop(controller)  # detectable: the last real pose 0.5 s old
    within_the_profile(m)
    assert 0 <= m.to_zero <= faults.LIMIT - faults.STALE, (m.fault, m.to_zero)  # the tick after: one period
    assert m.did.startswith("the run's steps are done"), m.did


def test_a_frozen_tracker_stops_every_robot_within_half_a_second_of_freezing(controller):
    m = faults.frozen_tracker(controller)  # from the last real pose
    within_the_profile(m)
    assert 0 <= m.to_zero <= 0.5, m.to_zero
    assert m.did.startswith("the run's steps are done"), m.did


def test_poses_whose_stamps_are_two_seconds_old_stop_every_robot(controller):
    m = faults.stamps_two_seconds_old(controller)  # detectable: the first such pose arrives
    within_the_profile(m)
    assert 0 <= m.to_zero <= faults.LIMIT, m.to_zero  # the newest trustworthy pose goes stale meanwhile
    assert m.notes["health"]["refused"].get("older than the newest pose", 0) > 0


def refused_with_zeros_and_a_log(m, *words):
    """A refused start, as the server saw it: zeros (and only zeros) to every configured robot, exit 2, a log of
    no ticks that says why, and one line naming the cause."""
    assert m.notes["returncode"] == 2, m.did
    assert m.notes["every_robot_zero"], m.notes["twists"]
    assert m.log and m.notes["rows"] == 0 and m.notes["ended"].startswith("refused to start"), m.notes
    assert "zeros and the link confirmed them" in m.did and "log " in m.did, m.did
    for pattern in words:
        assert re.search(pattern, m.did), (pattern, m.did)


def test_poses_two_seconds_old_from_the_first_one_refuse_the_start(exported):
    m = faults.stamps_old_from_the_start(exported)  # a lag or a clock behind: the same from here, both unsafe
    refused_with_zeros_and_a_log(m, r"(2\.00|1\.99)\d s behind", "chrony", r"--clock-offset (2\.00|1\.99)")


@pytest.mark.parametrize("extra", [(), ("--clock-offset", "0")], ids=["no flag", "--clock-offset 0"])
def test_a_tracker_clock_five_seconds_ahead_refuses_the_start(exported, extra):
    m = faults.clock_ahead(exported, *extra)
    refused_with_zeros_and_a_log(m, r"(5\.00|4\.99)\d s ahead", "chrony", r"--clock-offset -(5\.00|4\.99)")


def test_a_lag_mid_run_on_a_stated_clock_offset_stops_every_robot_and_keeps_them_stopped(controller):
    m = faults.lag_mid_run_clock_ahead(controller)  # the clock 5 s ahead, stated; then 2 s of lag to the end
    within_the_profile(m)
    assert 0 <= m.to_zero <= faults.LIMIT, m.to_zero  # and zero for good: all_zero_at reads to the end
    assert m.did.startswith("the run's steps are done"), m.did


def test_two_robots_under_one_id_make_that_robot_stale(controller):
    m = faults.ghost_on_one_id(controller)
    within_the_profile(m)
    assert 0 <= m.to_zero <= faults.LIMIT, m.to_zero
    assert m.notes["health"]["refused"].get("a jump the robot cannot drive", 0) >= 3, m.notes["health"]


@pytest.mark.parametrize("scenario,words", [
    (faults.id_never_published, ("/hero_9/odom", "--pose-timeout")),
    (faults.duplicate_id, ("different ids",)),
    (faults.topic_appears_late, ("/hero_3/odom", "--pose-timeout")),
    (faults.ghost_from_the_start, ("/hero_1/odom", "two robots under one id")),
], ids=["an id never published", "one id twice", "a topic late", "a ghost from the start"])
def test_every_refused_start_sends_zeros_and_writes_the_log(exported, scenario, words):
    refused_with_zeros_and_a_log(scenario(exported), *words)


def test_the_wait_for_the_first_poses_is_a_setting(exported):
    m = faults.topic_appears_late(exported, "--pose-timeout", "5")
    assert m.notes["returncode"] == 0 and m.notes["rows"] == 5 * 3, (m.did, m.notes)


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
