"""The export's contract as a contract, and the deploy command line: every damage and every bad line is one
line of error before anything connects or moves."""

import json
import socket
import threading

import numpy as np
import pytest
from r2bc.testing.extras import needs

needs("websockets")

from r2bc.testing import deploy_faults as faults  # noqa: E402
from r2bc.cli import main  # noqa: E402
from r2bc.policies import DECENTRALIZED, Team, save_policy  # noqa: E402
from r2bc.robot.deploy import check_deployable  # noqa: E402
from r2bc.robot.export import export  # noqa: E402
from r2bc.robot.runtime import CONTRACT, ContractError, content_hash, load  # noqa: E402
from r2bc.tasks.robots.profiles import HERO  # noqa: E402

NAV = faults.NAV


@pytest.fixture
def exported(tmp_path):
    team = Team.for_task(NAV, DECENTRALIZED, [0], (16, 16))
    save_policy(tmp_path / "policy.pt", team, NAV, method="r2bc")
    return export(tmp_path / "policy.pt", tmp_path / "exported")


def edit(folder, change, rehash=False):
    path = folder / CONTRACT
    contract = json.loads(path.read_text())
    change(contract)
    if rehash:  # as if someone rewrote the contract with its hash: the checks against the task must still hold
        contract["content_sha256"] = content_hash(contract)
    path.write_text(json.dumps(contract))


def one_line(exc) -> str:
    text = str(exc.value)
    assert "\n" not in text and text, text
    return text


DAMAGES = {
    "a newer format": (lambda c: c.update(format="r2bc-export/3"), "newer than this r2bc reads"),
    "an older format": (lambda c: c.update(format="r2bc-export/1"), "from an older r2bc"),
    "a newer r2bc": (lambda c: c.update(r2bc_version="9.9.9"), "written by r2bc 9.9.9, newer"),
    "no format": (lambda c: c.pop("format"), "not an r2bc export"),
    "a key deleted": (lambda c: c.pop("action"), "lacks action"),
    "a hash entry deleted": (lambda c: c["sha256"].pop("robot_1.npz"), "records no hash for it"),
    "bounds x 25": (lambda c: c["action"].update(high=[h * 25 for h in c["action"]["high"]]), "changed after export"),
    "control period edited": (lambda c: c.update(control_period_s=0.05), "changed after export"),
    "arena edited": (lambda c: c["arena"].update(metres_per_unit=1.5), "changed after export"),
    "profile edited": (lambda c: c["robot"].update(max_linear=0.3), "changed after export"),
    "kind joint": (lambda c: c.update(kind="joint"), "changed after export"),
}


@pytest.mark.parametrize("damage", DAMAGES, ids=list(DAMAGES))
def test_every_damage_to_the_contract_is_one_line(exported, damage):
    change, message = DAMAGES[damage]
    edit(exported, change)
    with pytest.raises(ContractError) as exc:
        load(exported)
    assert message in one_line(exc)


def test_a_truncated_contract_and_changed_weights_name_the_file(exported):
    text = (exported / CONTRACT).read_text()
    (exported / CONTRACT).write_text(text[: len(text) // 2])
    with pytest.raises(ContractError) as exc:
        load(exported)
    assert f"{exported / CONTRACT} is not valid JSON" in one_line(exc)
    (exported / CONTRACT).write_text(text)
    with np.load(exported / "robot_0.npz") as arrays:
        np.savez(exported / "robot_0.npz", **{k: v + 1 for k, v in arrays.items()})
    with pytest.raises(ContractError, match="robot_0.npz does not match the hash"):
        load(exported)


REHASHED = {
    "bounds x 25": (lambda c: c["action"].update(high=[h * 25 for h in c["action"]["high"]],
                                                 low=[v * 25 for v in c["action"]["low"]]), "beyond the robots' firmware"),
    "control period": (lambda c: c.update(control_period_s=0.05), "act every 0.1 s"),
    "arena": (lambda c: c["arena"].update(metres_per_unit=1.5), "not the one robot_navigation was simulated in"),
    "profile": (lambda c: c["robot"].update(firmware_max_linear=0.5), "robots with other firmware_max_linear"),
    "kind joint": (lambda c: c.update(kind="joint"), "a joint export of 3 robots has one file"),
}


@pytest.mark.parametrize("damage", REHASHED, ids=list(REHASHED))
def test_a_rewritten_contract_is_still_checked_against_the_task_and_the_robots(exported, damage):
    change, message = REHASHED[damage]
    edit(exported, change, rehash=True)
    with pytest.raises(ValueError) as exc:
        check_deployable(load(exported).contract, NAV, HERO)
    assert message in one_line(exc)


def test_the_shipped_contract_is_deployable(exported):
    arena = check_deployable(load(exported).contract, NAV, HERO)
    assert arena.metres_per_unit == 0.75


@pytest.fixture
def fake():
    server, goals = faults.server()
    yield server, goals
    server.close()


def run(capsys, *argv) -> str:
    code = main(["deploy", *map(str, argv)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("r2bc: error: ") and "\n" not in err and "Traceback" not in err, (code, err)
    return err


def goals_of(goals):
    return [f"{g:.3f}" for g in goals.reshape(-1)]


def test_bad_command_lines_are_one_line_errors_and_nothing_moves(exported, fake, capsys, tmp_path):
    server, goals = fake
    good = ["--link", "rosbridge", "--goals", *goals_of(goals)]
    free = socket.socket()
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    cases = {
        "nothing listens at": ["--url", f"ws://127.0.0.1:{port}"],
        "unknown host": ["--url", "ws://no-such-host.invalid:9090"],
        "must be a websocket URL": ["--url", "localhost:9090"],
        "needs 6 values": ["--url", server.url, "--goals", "0.1", "0.1", "0.2", "0.2"],
        "got 8": ["--url", server.url, "--goals", *["0.1"] * 8],
        "got 5": ["--url", server.url, "--goals", *["0.1"] * 5],
        "give 3 different ids (got 2": ["--url", server.url, "--robot-ids", "1", "2"],
        "(got 4": ["--url", server.url, "--robot-ids", "1", "2", "3", "4"],
        "must lie in the arena": ["--url", server.url, "--goals", "5", "0", "0", "0", "0", "0"],
        "has no contract.json": ["--url", server.url],
    }
    for message, extra in cases.items():
        folder = tmp_path if message == "has no contract.json" else exported
        argv = [folder, *good, *extra] if "--goals" not in extra else [folder, "--link", "rosbridge", *extra]
        assert message in run(capsys, *argv), message
    no_goals = run(capsys, exported, "--link", "rosbridge", "--url", server.url)
    assert "--goals: robot_navigation needs 6 values" in no_goals
    assert only_zeros_were_sent(server)


def only_zeros_were_sent(server) -> bool:
    """Nothing moved: a refused start sends the configured robots zeros (and nothing else)."""
    twists = [m["msg"] for _, m in server.received if m.get("op") == "publish"]
    return all(t["linear"]["x"] == 0.0 and t["angular"]["z"] == 0.0 for t in twists)


def test_a_server_that_never_completes_the_handshake_is_one_line(exported, capsys):
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    accepted = []
    threading.Thread(target=lambda: accepted.append(listener.accept()), daemon=True).start()
    try:
        err = run(capsys, exported, "--link", "rosbridge", "--url", f"ws://127.0.0.1:{listener.getsockname()[1]}",
                  "--goals", *["0.1"] * 6)
    finally:
        listener.close()
    assert "did not complete the websocket handshake" in err


def test_poses_on_another_topic_name_the_silent_topics(exported, fake, capsys):
    server, goals = fake
    server.wrong_topic = True
    err = run(capsys, exported, "--link", "rosbridge", "--url", server.url, "--goals", *goals_of(goals))
    assert "no pose on /hero_1/odom, /hero_2/odom, /hero_3/odom within 2 s" in err
    assert only_zeros_were_sent(server) and "every robot was sent zeros" in err
