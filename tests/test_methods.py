import torch

from r2bc.buffer import Demos
from r2bc.evaluate import evaluate, reference
from r2bc.literal import literal_r2bc
from r2bc.methods import Context, get_method, start

FAST = dict(hidden=(32, 32))


def _run(ctx, name, target):
    method = get_method(name)
    team, state = ctx.new_team(method.team_kind), start(ctx)
    while state["demos"] < target:
        state = method.advance(ctx, state, team, target)
    return team, state


def test_batched_r2bc_gives_the_buffers_of_the_literal_loop(nav, nav_expert):
    """Rounds between two updates, and several training seeds, run as one VMAS batch: same buffers.

    Round 0 (fresh policies) matches to float rounding. Later rounds follow policies fit in an ensemble of
    another size, whose weights differ in the last bits after hundreds of Adam steps, and 100 steps of
    contact dynamics amplify that: measured up to 3e-3 on observations of order 1.
    """
    ctx = Context(nav, nav_expert, [0, 1], 18, budget=9, **FAST)
    _, state = _run(ctx, "r2bc", 9)
    batched = Demos.from_state_dict(state["buffer"])
    for i, seed in enumerate(ctx.seeds):
        lit = literal_r2bc(nav, nav_expert, seed, 18, budget=9, hidden=FAST["hidden"])["demos"]
        torch.testing.assert_close(batched.keep[i], lit.keep[0])
        torch.testing.assert_close(batched.obs[i, :3], lit.obs[0, :3], atol=1e-5, rtol=0)
        torch.testing.assert_close(batched.label[i, :3], lit.label[0, :3], atol=1e-5, rtol=0)
        torch.testing.assert_close(batched.obs[i], lit.obs[0], atol=1e-2, rtol=0)
        torch.testing.assert_close(batched.label[i], lit.label[0], atol=1e-2, rtol=0)


def test_k_rounds_between_updates_follow_algorithm_1(nav, nav_expert):
    ctx = Context(nav, nav_expert, [3], 18, budget=12, k=2, **FAST)
    _, state = _run(ctx, "r2bc", 12)
    assert state["fits"] == 2  # after rounds 0 and 2 (c mod k == 0), not after 1 and 3
    lit = literal_r2bc(nav, nav_expert, 3, 18, budget=12, k=2, hidden=FAST["hidden"])["demos"]
    batched = Demos.from_state_dict(state["buffer"])
    # round 0 ran before any update; rounds 1-2 ran as one batch of 6 episodes under the first fit
    torch.testing.assert_close(batched.obs[:, :3], lit.obs[:, :3], atol=1e-5, rtol=0)
    torch.testing.assert_close(batched.obs[:, 3:9, :20], lit.obs[:, 3:9, :20], atol=1e-3, rtol=0)


def test_round_robin_labels_each_agent_equally(nav, nav_expert):
    ctx = Context(nav, nav_expert, [0], 18, budget=12, **FAST)
    _, state = _run(ctx, "r2bc", 12)
    demos = Demos.from_state_dict(state["buffer"])
    demonstrated = demos.keep.any(2)[0]  # [episodes, agents]
    assert (demonstrated.sum(1) == 1).all()  # one demonstrated agent per episode
    assert demonstrated.sum(0).tolist() == [4, 4, 4]
    assert demonstrated[:, 0].nonzero().flatten().tolist() == [0, 3, 6, 9]  # in turn


def test_joint_methods_keep_every_agent_and_share_demonstrations(nav, nav_expert):
    ctx = Context(nav, nav_expert, [0], 18, budget=6, **FAST)
    _, jbc = _run(ctx, "jbc", 6)
    _, dec = _run(ctx, "dec_jbc", 6)
    a, b = Demos.from_state_dict(jbc["buffer"]), Demos.from_state_dict(dec["buffer"])
    assert torch.equal(a.obs, b.obs) and a.n_episodes == 6
    alive = a.keep.any(-1)
    assert torch.equal(a.keep, alive[..., None].expand_as(a.keep))


def test_r2bc_learns_navigation(nav, nav_expert):
    """A method learns on a small task to a threshold: R2BC, 2 seeds, 24 demonstrations."""
    ctx = Context(nav, nav_expert, [0, 1], 18, budget=24)
    team, _ = _run(ctx, "r2bc", 24)
    ref = reference(nav, nav_expert)
    scores = ref.normalize(evaluate(nav, team.act, groups=2).returns.mean(1))
    assert scores.mean() > 0.6, scores
