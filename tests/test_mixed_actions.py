"""Agents that differ: VMAS's diff_drive (a differential-drive agent with 2 actions beside a holonomic one with 3)
and kinematic_bicycle (a steering bound of 30 degrees) through the rollout, the policies, the fit, the experts,
saving and the exported runtime."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from r2bc.buffer import Buffers
from r2bc.collect import Roles, collect, random_actor
from r2bc.demonstrators import ExpertDemonstrator
from r2bc.experts import Expert, load_expert
from r2bc.fit import FitSettings, fit
from r2bc.policies import DECENTRALIZED, JOINT, Team, load_policy, save_policy
from r2bc.tasks import get_task, observation_size


@pytest.fixture(scope="module")
def diff_drive():
    return get_task("vmas:diff_drive")


@pytest.fixture(scope="module")
def bicycle():
    return get_task("vmas:kinematic_bicycle")


def _group_expert(task, seed=0) -> Expert:
    """An expert of one network per kind of agent, as MAPPO trains them (r2bc.experts.mappo), weights drawn."""
    torch.manual_seed(seed)
    bounds = task.bounds
    groups = [{"agents": [i], "low": bounds.low[i, :size].tolist(), "high": bounds.high[i, :size].tolist()}
              for i, size in enumerate(task.action_sizes)]
    expert = Expert(observation_size(task), task.action_dim, [32], groups=groups)
    with torch.no_grad():
        for net in expert.nets:
            net[-1].weight.mul_(4.0)  # actions well inside (-1, 1), not all near 0
    return expert


def test_the_tasks_keep_each_agents_own_actions(diff_drive, bicycle):
    assert diff_drive.action_sizes == (2, 3) and diff_drive.action_dim == 3 and diff_drive.mixed_actions
    assert [diff_drive.controls_of(i) for i in range(2)] == ["forward-turn", "holonomic"]
    assert diff_drive.action_mask.tolist() == [[True, True, False], [True, True, True]]
    assert bicycle.action_sizes == (2, 3)
    assert bicycle.bounds.high[0].tolist() == pytest.approx([1.0, math.pi / 6, 1.0], abs=1e-6)
    assert get_task("navigation").action_mask is None and not get_task("navigation").mixed_actions
    # one agent's stick in the unit box -> its own units; the padding stays 0 once clamped
    assert bicycle.from_unit(torch.tensor([1.0, 1.0, 1.0]), 0).tolist() == pytest.approx([1.0, math.pi / 6, 1.0])
    clamped = bicycle.clamp(torch.full((2, 3), 5.0))
    torch.testing.assert_close(clamped, torch.tensor([[1.0, math.pi / 6, 0.0], [1.0, 1.0, 1.0]]))


def test_a_rollout_sends_each_agent_its_own_actions_and_records_the_padding_as_zero(bicycle):
    episodes = collect(bicycle, torch.tensor([[1, 2, 3]]), Roles(others=random_actor(bicycle, torch.Generator())))
    action = episodes.action[episodes.alive]  # [steps, N, A]
    assert (action[:, 0, 2] == 0).all(), "agent 0 takes 2 actions: its third is padding"
    assert action[:, 0, 1].abs().max() <= math.pi / 6 + 1e-6 and action[:, 0, 1].abs().max() > 0.4
    assert action[:, 1].abs().max() <= 1.0 and (action[:, 1, 2] != 0).any()


@pytest.mark.parametrize("kind", [DECENTRALIZED, JOINT])
def test_the_policies_learn_each_agents_actions_from_an_expert_of_two_networks(bicycle, kind):
    """Behaviour cloning of a two-group expert: the team's actions approach the expert's on states it never saw
    (10x less error than before fitting), its padding is exactly 0, and a joint network outputs 2 + 3 values."""
    expert = _group_expert(bicycle)
    train = collect(bicycle, torch.tensor([list(range(40))]), Roles(ExpertDemonstrator(expert)))
    unseen = collect(bicycle, torch.tensor([list(range(100, 110))]), Roles(ExpertDemonstrator(expert)))
    team = Team.for_task(bicycle, kind, [0], hidden=(64, 64))
    if kind == JOINT:
        assert team.net.sizes[-1] == 5
    obs, target = unseen.obs[unseen.alive][None], unseen.label[unseen.alive][None]
    error = lambda: ((bicycle.to_unit(team.act(obs)) - bicycle.to_unit(target)) ** 2)[..., bicycle.action_mask].mean()
    before = error()
    fit(team, Buffers(train.obs, train.label, train.keep), FitSettings(max_steps=3000))
    after = error()
    assert after < before / 10, (float(before), float(after))
    assert (team.act(obs)[..., 0, 2] == 0).all()


def test_a_saved_mixed_team_and_expert_load_the_same(bicycle, tmp_path):
    team = Team.for_task(bicycle, JOINT, [0, 1], hidden=(16,))
    save_policy(tmp_path / "p.pt", team, bicycle, method="jbc")
    loaded, info = load_policy(tmp_path / "p.pt")
    obs = torch.randn(2, 4, 2, observation_size(bicycle))
    assert torch.equal(loaded.act(obs), team.act(obs)) and info["action_sizes"] == [2, 3]
    expert = _group_expert(bicycle)
    expert.save(tmp_path / "e.pt", bicycle)
    assert torch.equal(load_expert(bicycle, tmp_path / "e.pt")(obs), expert(obs))
    with pytest.raises(ValueError, match="differ"):  # an expert of two groups for a task of agents all alike
        load_expert(replace(bicycle, agent_actions=(), agent_controls=()), tmp_path / "e.pt")


@pytest.mark.parametrize("kind", [DECENTRALIZED, JOINT])
def test_the_exported_runtime_acts_as_the_team(bicycle, kind, tmp_path):
    from r2bc.robot.export import export
    from r2bc.robot.runtime import load

    team = Team.for_task(bicycle, kind, [3], hidden=(16, 16))
    save_policy(tmp_path / "run" / "policy.pt", team, bicycle, method="r2bc")
    controller = load(export(tmp_path / "run" / "policy.pt", tmp_path / "export"))
    obs = torch.randn(6, 2, observation_size(bicycle))
    want = team.act(obs[None])[0].numpy()
    got = np.stack([controller.act(o.numpy()) for o in obs])
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert (got[:, 0, 2] == 0).all() and controller.contract["action"]["sizes"] == [2, 3]
