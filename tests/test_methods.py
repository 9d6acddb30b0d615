import pytest
import torch

from r2bc.buffer import Buffers
from r2bc.collect import collect
from r2bc.evaluate import evaluate, reference
from r2bc.methods import METHODS, Context, get_method
from r2bc.testing.literal_r2bc import literal_r2bc

FAST = dict(hidden=(32, 32))


def _run(ctx, name, target):
    method = get_method(name)
    team, state = ctx.new_team(method.team_kind), ctx.start()
    while state.demos < target:
        state = method.advance(ctx, state, team, target)
    return team, state


@pytest.mark.slow
def test_batched_r2bc_gives_the_buffers_of_the_literal_loop(nav, nav_expert, nav_demonstrator):
    """Rounds between two updates, and several training seeds, run as one VMAS batch: same buffers.

    Round 0 (fresh policies) matches to float rounding. Later rounds follow policies fit in an ensemble of
    another size, whose weights differ in the last bits after hundreds of Adam steps, and 100 steps of
    contact dynamics amplify that: measured up to 3e-3 on observations of order 1.
    """
    ctx = Context(nav, nav_demonstrator, [0, 1], budget=9, **FAST)
    _, state = _run(ctx, "r2bc", 9)
    batched = state.buffer
    for i, seed in enumerate(ctx.seeds):
        lit = literal_r2bc(nav, nav_demonstrator, seed, budget=9, hidden=FAST["hidden"])["demos"]
        torch.testing.assert_close(batched.keep[i], lit.keep[0])
        torch.testing.assert_close(batched.obs[i, :3], lit.obs[0, :3], atol=1e-5, rtol=0)
        torch.testing.assert_close(batched.label[i, :3], lit.label[0, :3], atol=1e-5, rtol=0)
        torch.testing.assert_close(batched.obs[i], lit.obs[0], atol=1e-2, rtol=0)
        torch.testing.assert_close(batched.label[i], lit.label[0], atol=1e-2, rtol=0)


@pytest.mark.slow
def test_k_rounds_between_updates_follow_algorithm_1(nav, nav_expert, nav_demonstrator):
    ctx = Context(nav, nav_demonstrator, [3], budget=12, k=2, **FAST)
    _, state = _run(ctx, "r2bc", 12)
    assert state.fits == 2  # after rounds 0 and 2 (c mod k == 0), not after 1 and 3
    lit = literal_r2bc(nav, nav_demonstrator, 3, budget=12, k=2, hidden=FAST["hidden"])["demos"]
    batched = state.buffer
    # round 0 ran before any update; rounds 1-2 ran as one batch of 6 episodes under the first fit
    torch.testing.assert_close(batched.obs[:, :3], lit.obs[:, :3], atol=1e-5, rtol=0)
    torch.testing.assert_close(batched.obs[:, 3:9, :20], lit.obs[:, 3:9, :20], atol=1e-3, rtol=0)


def test_round_robin_labels_each_agent_equally(nav, nav_expert, nav_demonstrator):
    ctx = Context(nav, nav_demonstrator, [0], budget=12, **FAST)
    _, state = _run(ctx, "r2bc", 12)
    demos = state.buffer
    demonstrated = demos.keep.any(2)[0]  # [episodes, agents]
    assert (demonstrated.sum(1) == 1).all()  # one demonstrated agent per episode
    assert demonstrated.sum(0).tolist() == [4, 4, 4]
    assert demonstrated[:, 0].nonzero().flatten().tolist() == [0, 3, 6, 9]  # in turn


def test_joint_methods_keep_every_agent_and_share_demonstrations(nav, nav_expert, nav_demonstrator):
    ctx = Context(nav, nav_demonstrator, [0], budget=6, **FAST)
    _, jbc = _run(ctx, "jbc", 6)
    _, dec = _run(ctx, "dec_jbc", 6)
    a, b = jbc.buffer, dec.buffer
    assert torch.equal(a.obs, b.obs) and a.n_episodes == 6
    alive = a.keep.any(-1)
    assert torch.equal(a.keep, alive[..., None].expand_as(a.keep))


@pytest.mark.slow
def test_r2bc_learns_navigation(nav, nav_expert, nav_demonstrator):
    """A method learns on a small task to a threshold: R2BC, 2 seeds, 24 demonstrations."""
    ctx = Context(nav, nav_demonstrator, [0, 1], budget=24)
    team, _ = _run(ctx, "r2bc", 24)
    ref = reference(nav, nav_expert)
    scores = ref.normalize(evaluate(nav, team.act, groups=2).returns.mean(1))
    assert scores.mean() > 0.6, scores


def test_dart_executes_noisy_actions_and_stores_clean_labels(nav, nav_expert, nav_demonstrator):
    ctx = Context(nav, nav_demonstrator, [0], budget=9, **FAST)
    method = get_method("dart")
    team, state = ctx.new_team(method.team_kind), ctx.start()
    state = method.advance(ctx, state, team, 9)
    assert state.dart_sigma2.min() > 0  # re-estimated from the learner's error
    # the round that the noise drives: labels must be the expert's clean action in each visited state
    state = method.advance(ctx, state, team, 9)
    demos = state.buffer
    new = Buffers(demos.obs[:, 3:], demos.label[:, 3:], demos.keep[:, 3:])
    kept = new.keep
    torch.testing.assert_close(new.label[kept], nav_expert(new.obs)[kept], rtol=0, atol=1e-5)
    # the executed actions were not the labels: the next observation's velocity shows the noise
    rerun = collect(nav, ctx.train_seeds(range(3, 6)), nav_expert)
    assert not torch.allclose(rerun.obs[:, :, 5], new.obs[:, :, 5])


def test_dagger_relabels_every_visited_state(nav, nav_expert, nav_demonstrator):
    ctx = Context(nav, nav_demonstrator, [0], budget=9, **FAST)
    method = get_method("dagger")
    team, state = ctx.new_team(method.team_kind), ctx.start()
    for _ in range(3):
        state = method.advance(ctx, state, team, 9)
    demos = state.buffer
    assert state.fits == 3 and demos.n_episodes == 9
    alive = demos.keep.any(-1)
    assert torch.equal(demos.keep, alive[..., None].expand_as(demos.keep))  # every agent, every visited step
    torch.testing.assert_close(demos.label[demos.keep], nav_expert(demos.obs)[demos.keep], rtol=0, atol=1e-5)


@pytest.mark.parametrize("name", ["dagger", "dart"])
def test_decentralized_dagger_and_dart_take_the_same_corrections_into_one_network_per_agent(nav, nav_demonstrator,
                                                                                         name):
    """Round 0 of DAgger (beta = 1) and DART (no noise yet) is the expert's alone: the joint and the
    decentralized variant collect the same episodes; from round 1 each follows its own learner."""
    ctx = Context(nav, nav_demonstrator, [0], budget=6, **FAST)
    joint_team, joint = _run(ctx, name, 3)
    dec_team, dec = _run(ctx, f"dec_{name}", 3)
    assert joint_team.kind == "joint" and joint_team.net.n_models == 1
    assert dec_team.kind == "decentralized" and dec_team.net.n_models == nav.n_agents
    assert torch.equal(joint.buffer.obs, dec.buffer.obs) and torch.equal(joint.buffer.label, dec.buffer.label)
    _, dec = _run(ctx, f"dec_{name}", 6)
    assert dec.fits == 2 and dec.buffer.n_episodes == 6
    later = dec.buffer.keep[:, 3:]
    assert torch.equal(later, later.any(-1, keepdim=True).expand_as(later))  # every agent labelled, every step


def test_offline_noop_fits_once_and_others_stand_still(nav, nav_expert, nav_demonstrator):
    ctx = Context(nav, nav_demonstrator, [0], budget=9, **FAST)
    method = get_method("offline_noop")
    team, state = ctx.new_team(method.team_kind), ctx.start()
    state = method.advance(ctx, state, team, 9)
    assert state.fits == 1 and state.demos == 9  # all three rounds, one fit
    demos = state.buffer
    # a no-op agent never moves: its velocity (obs 2:4) stays zero unless pushed by a collision
    not_demo = ~demos.keep.any(2, keepdim=True).expand_as(demos.keep) & demos.keep.any(-1, keepdim=True)
    assert demos.obs[..., 2:4][not_demo].abs().median() < 1e-6


def test_centralized_r2bc_uses_one_joint_network_and_masks_labels(nav, nav_expert, nav_demonstrator):
    ctx = Context(nav, nav_demonstrator, [0], budget=6, **FAST)
    team, state = _run(ctx, "central_r2bc", 6)
    assert team.kind == "joint" and team.net.n_models == 1
    demos = state.buffer
    assert (demos.keep.sum(-1) <= 1).all()  # one labelled agent per step


@pytest.mark.slow
@pytest.mark.parametrize("name,budget", [("dagger", 24), ("dart", 24), ("offline_random", 24), ("central_r2bc", 48)])
def test_other_methods_learn_navigation(nav, nav_expert, nav_demonstrator, name, budget):
    """Centralized R2BC gets 48: its joint network sees only one agent's labels per step and learns slower
    (paper section VI; 0.25 at 24 demonstrations on seed 0, where standing still scores about 0.2)."""
    ctx = Context(nav, nav_demonstrator, [0], budget=budget)
    team, _ = _run(ctx, name, budget)
    ref = reference(nav, nav_expert)
    score = ref.normalize(evaluate(nav, team.act).returns.mean()).item()
    assert score > 0.5, score


ALL_METHODS = list(METHODS)


@pytest.mark.slow
@pytest.mark.parametrize("name", ALL_METHODS)
def test_a_seed_does_not_depend_on_the_seeds_beside_it(nav, nav_demonstrator, name):
    """Seed 1's buffers after two rounds are the same alone and beside seeds 0 and 2: each seed draws its
    exploration from its own stream and DART estimates its noise per seed.

    The first round matches to 1e-5. The only difference left in the second is float rounding: it follows
    policies fit in an ensemble of another size (measured: 1.2e-5 at most)."""
    budget = 2 * nav.n_agents
    alone_ctx = Context(nav, nav_demonstrator, [1], budget=budget, **FAST)
    crowd_ctx = Context(nav, nav_demonstrator, [0, 1, 2], budget=budget, **FAST)
    _, alone = _run(alone_ctx, name, budget)
    _, crowd = _run(crowd_ctx, name, budget)
    a, c = alone.buffer, crowd.buffer
    assert torch.equal(a.keep[0], c.keep[1]), "the buffers differ in which steps they hold"
    for episodes, tol in [(slice(0, nav.n_agents), 1e-5), (slice(nav.n_agents, budget), 1e-4)]:
        kept = a.keep[0, episodes]
        torch.testing.assert_close(a.obs[0, episodes][kept], c.obs[1, episodes][kept], atol=tol, rtol=0)
        torch.testing.assert_close(a.label[0, episodes][kept], c.label[1, episodes][kept], atol=tol, rtol=0)
    if name.endswith("dart"):
        torch.testing.assert_close(alone.dart_sigma2[0], crowd.dart_sigma2[1], atol=1e-6, rtol=1e-4)
        assert not torch.allclose(crowd.dart_sigma2[0], crowd.dart_sigma2[1])  # each seed its own noise


def test_methods_that_need_relabelling_refuse_a_person(nav):
    from r2bc.demonstrators import Person

    for name in ALL_METHODS:
        method = get_method(name)
        if method.needs_relabel:
            with pytest.raises(ValueError, match=f"{name} needs a demonstrator that can label any state"):
                method.check_demonstrator(Person(3, 2))
        else:
            method.check_demonstrator(Person(3, 2))
