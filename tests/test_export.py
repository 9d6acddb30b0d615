"""Export and the numpy runtime: parity with Team.act, ONNX parity, no torch on import, tamper check."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from r2bc.policies import DECENTRALIZED, JOINT, Team, save_policy
from r2bc.robot.export import export
from r2bc.robot.runtime import load
from r2bc.tasks import get_task


def _policy(tmp_path, kind, task_name="robot_navigation", seeds=(0, 1)):
    task = get_task(task_name)
    team = Team.for_task(task, kind, list(seeds), (32, 32))
    with torch.no_grad():
        for w in team.net.weights:
            w.mul_(2.0)  # into tanh's curved part
    path = tmp_path / f"{kind}.pt"
    save_policy(path, team, task, method="r2bc" if kind == DECENTRALIZED else "jbc")
    return team, path


@pytest.mark.parametrize("kind", [DECENTRALIZED, JOINT])
def test_the_numpy_runtime_and_onnx_reproduce_the_policies(tmp_path, kind):
    team, path = _policy(tmp_path, kind)
    out = export(path, tmp_path / "exported", seed_index=1, onnx=True)
    contract = json.loads((out / "contract.json").read_text())
    assert contract["kind"] == kind and contract["robot"]["name"] == "hero" and contract["control_period_s"] == 0.1
    assert contract["action"]["high"] == list(get_task("robot_navigation").action_high)
    assert len(contract["observation"]["layout"]) == contract["observation"]["size"] == 20
    controller = load(out)
    obs = torch.randn(64, 3, 20)
    expected = team.act(obs[None].expand(2, -1, -1, -1).contiguous())[1]  # training seed 1
    got = np.stack([controller.act(o.numpy()) for o in obs])
    np.testing.assert_allclose(got, expected.numpy(), atol=1e-5, rtol=0)
    import onnxruntime

    for k, name in enumerate(contract["onnx"]):
        session = onnxruntime.InferenceSession(str(out / name))
        x = obs.reshape(64, -1) if kind == JOINT else obs[:, k]
        y = session.run(None, {"observation": x.numpy()})[0]
        ref = got.reshape(64, -1) if kind == JOINT else got[:, k]
        np.testing.assert_allclose(y, ref, atol=1e-5, rtol=0)
    if kind == JOINT:
        assert "cannot run one per robot" in contract["note"] and contract["files"] == ["joint.npz"]


def test_importing_the_runtime_imports_no_torch():
    code = ("import sys, r2bc.robot.runtime; bad = [m for m in sys.modules if m.split('.')[0] in "
            "('torch', 'vmas', 'pandas')]; print(bad); sys.exit(1 if bad else 0)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def test_changed_weights_and_bad_observations_are_refused(tmp_path):
    _, path = _policy(tmp_path, DECENTRALIZED)
    out = export(path, tmp_path / "exported")
    controller = load(out)
    with pytest.raises(ValueError, match=r"observations must be \[3, 20\]"):
        controller.act(np.zeros((3, 18)))
    with pytest.raises(ValueError, match="must be finite"):
        controller.act(np.full((3, 20), np.nan))
    with np.load(out / "robot_0.npz") as arrays:
        changed = {k: v + (k == "b0") for k, v in arrays.items()}
    np.savez(out / "robot_0.npz", **changed)
    with pytest.raises(ValueError, match="does not match the hash"):
        load(out)
