import torch

from r2bc.buffer import Buffers
from r2bc.collect import collect
from r2bc.fit import FitSettings, fit, masked_mse, model_data
from r2bc.policies import DECENTRALIZED, JOINT, Team, TeamShape

NAV_SHAPE = TeamShape(n_agents=3, obs_dim=18, action_dim=2)


def _demos(task, expert, S=2, M=3):
    seeds = torch.arange(S * M).view(S, M) + 100
    ep = collect(task, seeds, expert)
    return Buffers.empty(S, task.horizon, task.n_agents, ep.obs.shape[-1], 2).add(ep)


def test_save_then_load_gives_the_same_policy(nav, tmp_path):
    team = Team(DECENTRALIZED, [0, 1], NAV_SHAPE)
    obs = torch.randn(2, 5, 3, 18)
    torch.save(team.state_dict(), tmp_path / "team.pt")
    other = Team(DECENTRALIZED, [0, 1], NAV_SHAPE)
    other.net.weights[0].data.add_(1.0)
    other.load_state_dict(torch.load(tmp_path / "team.pt", weights_only=True))
    torch.testing.assert_close(team.act(obs), other.act(obs), rtol=0, atol=0)


def test_decentralized_agent_sees_only_its_own_observation():
    team = Team(DECENTRALIZED, [0], NAV_SHAPE)
    obs = torch.randn(1, 4, 3, 18)
    changed = obs.clone()
    changed[:, :, 1] += 1.0
    a, b = team.act(obs), team.act(changed)
    torch.testing.assert_close(a[:, :, [0, 2]], b[:, :, [0, 2]], rtol=0, atol=0)
    assert not torch.allclose(a[:, :, 1], b[:, :, 1])


def test_masked_agent_gets_exactly_zero_gradient(nav, nav_expert):
    """Centralized R2BC: a joint network whose loss is masked to the demonstrated agent's outputs."""
    demos = _demos(nav, nav_expert, S=1, M=2)
    demos.keep[..., 1:] = False  # only agent 0 demonstrated
    team = Team(JOINT, [0], NAV_SHAPE)
    train, _ = model_data(team, demos, holdout=0.1)
    loss = masked_mse(team.net(train.x), train.y, train.w).sum()
    grad_out = torch.autograd.grad(loss, team.net.weights[-1])[0]  # [1, hidden, N*A]
    assert (grad_out[..., 2:] == 0).all()  # agents 1 and 2's outputs: exactly zero
    assert (grad_out[..., :2] != 0).any()


def test_fit_learns_the_expert_and_stops(nav, nav_expert):
    demos = _demos(nav, nav_expert)
    team = Team(DECENTRALIZED, [0, 1], NAV_SHAPE)
    train, _ = model_data(team, demos, 0.1)
    before = masked_mse(team.net(train.x), train.y, train.w)
    report = fit(team, demos, FitSettings(max_steps=3000))
    assert report.steps < 3000  # the plateau rule stopped it
    assert (report.train_loss < 0.1 * before).all()
    # warm start: refitting on the same data stops far sooner than the first fit
    assert fit(team, demos, FitSettings(max_steps=3000), fit_index=1).steps <= report.steps / 3


def test_models_fit_together_equal_models_fit_alone(nav, nav_expert):
    demos = _demos(nav, nav_expert)
    together = Team(DECENTRALIZED, [0, 1], NAV_SHAPE)
    fit(together, demos, FitSettings(max_steps=200))
    alone = Team(DECENTRALIZED, [1], NAV_SHAPE)
    fit(alone, Buffers(demos.obs[1:], demos.label[1:], demos.keep[1:]), FitSettings(max_steps=200))
    obs = torch.randn(1, 6, 3, 18)
    torch.testing.assert_close(together.act(obs.expand(2, -1, -1, -1))[1], alone.act(obs)[0], atol=1e-5, rtol=1e-4)


def test_bounded_actions_are_fit_in_the_unit_box_and_come_out_in_the_task_units(nav, nav_expert):
    """A task whose actions are (v, w) with v in [-0.2, 0.2] and w in [-8, 8]: the policies act within those
    bounds, and the fit learns labels of either size equally well (it trains on them scaled to [-1, 1])."""
    import dataclasses

    from r2bc.collect import random_actor

    task = dataclasses.replace(nav, action_low=(-0.2, -8.0), action_high=(0.2, 8.0))
    demos = _demos(nav, nav_expert)
    demos = Buffers(demos.obs, task.from_unit(demos.label), demos.keep)  # the expert's labels in those units
    team = Team(DECENTRALIZED, [0, 1], TeamShape(3, 18, 2, task.action_low, task.action_high))
    fit(team, demos, FitSettings(max_steps=400))
    pred = team.act(demos.obs.flatten(1, 2))
    assert (pred[..., 0].abs() <= 0.2).all() and (pred[..., 1].abs() <= 8).all()
    err = (team.to_unit(pred) - team.to_unit(demos.label.flatten(1, 2))) ** 2
    kept = demos.keep.flatten(1, 2)
    assert err[kept][:, 0].mean() < 0.05 and err[kept][:, 1].mean() < 0.05  # both dimensions learned
    a = random_actor(task, torch.Generator().manual_seed(0))(torch.zeros(4, 1000, 3, 18))
    assert a[..., 0].abs().max() <= 0.2 and a[..., 1].abs().max() > 7
    torch.testing.assert_close(task.clamp(torch.tensor([1.0, -9.0])), torch.tensor([0.2, -8.0]))


def test_the_hidden_layers_relu_is_torchs_bitwise_values_and_gradients():
    from r2bc.policies import _relu

    x = torch.randn(7, 33, 64).requires_grad_()
    g = torch.randn(7, 33, 64)
    ours = _relu(x)
    (ours_grad,) = torch.autograd.grad(ours, x, g)
    theirs = torch.relu(x)
    (theirs_grad,) = torch.autograd.grad(theirs, x, g)
    assert torch.equal(ours, theirs) and torch.equal(ours_grad, theirs_grad)
