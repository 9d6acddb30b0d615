import pytest
import torch

from r2bc.collect import collect, random_actor
from r2bc.evaluate import eval_seeds, evaluate
from r2bc.tasks import PAPER_TASKS, TASKS, get_task, make_env, reset_episodes


def test_paper_agent_counts_and_horizon():
    assert {n: TASKS[n].n_agents for n in PAPER_TASKS} == {"navigation": 3, "balance": 3, "buzz_wire": 2, "transport": 3}
    assert all(TASKS[n].horizon == 100 for n in PAPER_TASKS)


def test_unknown_task_is_refused():
    with pytest.raises(ValueError, match="unknown task 'navigaton'.*navigation"):
        get_task("navigaton")


@pytest.mark.parametrize("name", list(TASKS))
def test_initial_state_depends_only_on_its_seed(name):
    task = get_task(name)
    alone = reset_episodes(make_env(task, 1), [1234])
    batched = reset_episodes(make_env(task, 4), [7, 8, 1234, 9])
    for a, b in zip(alone, batched):
        torch.testing.assert_close(a[0], b[2])


@pytest.mark.parametrize("name", PAPER_TASKS)
def test_an_episode_is_bitwise_the_same_alone_and_in_any_batch(name):
    """Its seed comes back in the batch (reset once and copied, or reset again where copies are not exact),
    rows are reset after it (buzz wire's joints were recomputed then): 40 steps of the same actions, bitwise."""
    task = get_task(name)

    def run(seeds):
        env = make_env(task, len(seeds))
        obs, frames = reset_episodes(env, seeds), []
        for t in range(40):
            frames.append(torch.stack([o.clone() for o in obs]))
            actions = [torch.sin(o[:, :1] * 3 + 0.1 * t + a).expand(-1, env.get_agent_action_size(agent))
                       for a, (o, agent) in enumerate(zip(obs, env.agents))]  # elementwise: row by row
            obs = env.step(actions)[0]
        return torch.stack(frames)  # [step, agent, episode, obs]

    alone = run([1234])[:, :, 0]
    batch = run([7, 1234, 8, 1234, 9])
    assert torch.equal(alone, batch[:, :, 1]) and torch.equal(alone, batch[:, :, 3])


@pytest.mark.parametrize("name", PAPER_TASKS)
def test_resets_give_vmas_reset_at_seeded_alone_and_leave_every_random_state_as_it_was(name):
    """reset_episodes seeds the generators in place around VMAS's unwrapped reset (its speed): it must give
    the episodes a seeded ``reset_at`` gives, and leave the process's and VMAS's random states untouched."""
    import random

    import numpy as np
    from vmas.simulator.environment import Environment

    from r2bc.tasks.envs import _episode_tensors, _reset_one, _settle_joints

    task, seeds = get_task(name), [5, 6, 7, 8]
    states = lambda: (torch.random.get_rng_state(), np.random.get_state()[1].copy(), random.getstate(),
                      [torch.Tensor(s) if isinstance(s, torch.Tensor) else s for s in Environment.vmas_random_state])
    torch.manual_seed(3), np.random.seed(3), random.seed(3)
    fast = make_env(task, len(seeds))
    before = states()
    reset_episodes(fast, seeds)
    after = states()
    assert torch.equal(before[0], after[0]) and np.array_equal(before[1], after[1]) and before[2] == after[2]
    assert torch.equal(before[3][0], after[3][0]) and before[3][2] == after[3][2]
    slow = make_env(task, len(seeds))
    for i, seed in enumerate(seeds):
        _reset_one(slow, i, seed)
    _settle_joints(slow)
    slow.get_from_scenario(get_observations=True, get_rewards=False, get_infos=False, get_dones=False)
    assert all(torch.equal(a, b) for a, b in zip(_episode_tensors(fast), _episode_tensors(slow)))


@pytest.mark.parametrize("name", PAPER_TASKS)
def test_a_copied_episode_is_the_episode_on_every_paper_task(name):
    """Every paper task's episode copies are exact, so a lockstep batch's repeated evaluation seeds are reset
    once (buzz wire's were reset one by one: the copy missed its ball and joint landmarks)."""
    from r2bc.tasks.envs import _copies_are_exact

    assert _copies_are_exact(make_env(get_task(name), 3))


def test_evaluation_episodes_do_not_depend_on_what_ran_before(nav):
    first = evaluate(nav, lambda o: torch.zeros(*o.shape[:-1], 2))
    # disturb every random state VMAS and torch hold, then build envs of other sizes
    torch.manual_seed(999)
    make_env(nav, 7).reset(seed=5)
    collect(nav, torch.tensor([[3, 4, 5]]), random_actor(nav, torch.Generator().manual_seed(0)))
    again = evaluate(nav, lambda o: torch.zeros(*o.shape[:-1], 2), groups=2)
    torch.testing.assert_close(first.obs[0, :, 0], again.obs[1, :, 0])
    assert len(eval_seeds()) == 50 and len(set(eval_seeds().tolist())) == 50


def test_return_stops_at_first_done():
    # balance's random policy keeps collecting the -10 fall penalty after done unless the return is masked
    task = get_task("balance")
    ep = collect(task, torch.arange(20).view(1, 20), random_actor(task, torch.Generator().manual_seed(0)))
    assert (ep.reward[~ep.alive] == 0).all()
    assert ep.returns.mean() > -40  # unmasked it is about -200
    fell = ~ep.alive[..., -1]
    assert fell.any()


def test_probe_records_the_env_state_behind_each_observation(nav):
    """collect's probe reads the env before each step: here the agents' positions, which navigation's
    observations also start with."""
    positions = lambda env: torch.stack([a.state.pos for a in env.world.agents], 1)
    seeds = torch.tensor([[11, 12], [13, 14]])
    episodes = collect(nav, seeds, random_actor(nav, torch.Generator().manual_seed(0)), probe=positions)
    assert episodes.probe.shape == (2, 2, nav.horizon, nav.n_agents, 2)
    alive = episodes.alive
    torch.testing.assert_close(episodes.probe[alive], episodes.obs[..., 0:2][alive])


@pytest.mark.slow
def test_the_final_distance_is_where_the_episode_ended():
    """buzz wire: the ball's distance to its goal at the first done (a random policy collides early), frozen
    after it; the probe reads the same distance before each step."""
    from r2bc.tasks import goal_distance

    task = get_task("buzz_wire")
    distance = lambda env: goal_distance(env.scenario)
    ep = collect(task, torch.arange(6).view(1, 6), random_actor(task, torch.Generator().manual_seed(0)),
                 probe=distance)
    ended = ep.alive.sum(-1) - 1  # the last step taken, whose result is the final state
    assert (ended < task.horizon - 1).any()  # some episodes collided and stopped early
    assert ep.final_distance.shape == (1, 6) and (ep.final_distance > 0).all()
    # the distance before the last step is close to the one after it (one step of motion)
    before_last = ep.probe[0, torch.arange(6), ended[0]]
    assert torch.allclose(before_last, ep.final_distance[0], atol=0.05)
