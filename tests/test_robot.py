"""The robot tasks: profiles, differential-drive dynamics, one observation builder for simulation and the world."""

import json

import pytest
import torch

from r2bc.collect import collect, random_actor
from r2bc.tasks import get_task, make_env, reset_episodes
from r2bc.tasks.robots.observe import mock_lidar
from r2bc.tasks.robots.profiles import ARENA, HERO, load_profile

ROBOT_TASKS = ["robot_navigation", "block_pushing"]


def test_the_hero_profile_says_where_each_number_comes_from(tmp_path):
    assert (HERO.footprint_radius * 2, HERO.wheel_separation) == (0.0737, 0.063)
    assert (HERO.firmware_max_linear, HERO.firmware_max_angular, HERO.command_timeout) == (0.20, 8.0, 1.0)
    assert (HERO.max_linear, HERO.max_angular) == (0.15, 2.0)  # its teleoperation defaults
    numbers = [f for f, v in vars(HERO).items() if isinstance(v, float)]
    assert set(numbers) <= set(HERO.sources)
    custom = tmp_path / "slow.json"
    custom.write_text(json.dumps({**{k: v for k, v in vars(HERO).items()}, "name": "slow", "max_linear": 0.05}))
    assert load_profile(str(custom)).max_linear == 0.05
    with pytest.raises(ValueError, match="unknown robot profile 'hera'"):
        load_profile("hera")
    custom.write_text(json.dumps({**vars(HERO), "max_linear": 0.5}))
    with pytest.raises(ValueError, match="exceed the firmware's"):
        load_profile(str(custom))


@pytest.mark.parametrize("name", ROBOT_TASKS)
def test_robots_drive_differentially_within_the_profile(name):
    """A forward command moves a robot v * dt a step along its heading; a turn command turns it w * dt in
    place; commands beyond the profile are clamped to it. (Navigation's two physics substeps lag the first step
    from rest by a quarter of it: 5 steps from rest cover 4.75 v dt there; measured, then steady.)"""
    task = get_task(name)
    v_max, w_max = task.action_high
    assert v_max == pytest.approx(HERO.max_linear / ARENA.metres_per_unit) and w_max == HERO.max_angular
    assert task.controls == "forward-turn" and task.horizon * task.dt == 30.0
    env = make_env(task, 2)
    reset_episodes(env, [5, 6])
    agent = env.world.agents[0]
    heading = agent.state.rot[:, 0].clone()
    forward = lambda: env.step([task.clamp(torch.tensor([[1.0, 0.0]] * 2))] + [torch.zeros(2, 2)] * 2)
    forward()  # from rest
    start, steps = agent.state.pos.clone(), 5
    for _ in range(steps):
        forward()  # v beyond the limit: clamped to it
    moved = agent.state.pos - start
    along = moved[:, 0] * torch.cos(heading) + moved[:, 1] * torch.sin(heading)
    torch.testing.assert_close(along, torch.full((2,), v_max * task.dt * steps), rtol=0.03, atol=0)
    turn = lambda: env.step([torch.tensor([[0.0, w_max]] * 2)] + [torch.zeros(2, 2)] * 2)
    turn()
    before = agent.state.rot[:, 0].clone()
    turn()
    torch.testing.assert_close(agent.state.rot[:, 0] - before, torch.full((2,), w_max * task.dt), rtol=0.03, atol=0)


@pytest.mark.parametrize("name", ROBOT_TASKS)
def test_the_observation_builder_reproduces_the_simulator(name):
    """A tracker reports poses in metres; converted to VMAS units and given to the same builder, they give
    the observation the simulator gave its policies, at every step of random episodes."""
    task = get_task(name)
    env = make_env(task, 3)
    obs = torch.stack(reset_episodes(env, [10, 11, 12]), 1)
    scenario = env.scenario
    g = torch.Generator().manual_seed(0)
    mpu = ARENA.metres_per_unit
    for _ in range(40):
        state = scenario.world_state()
        tracked = {k: (v * mpu if k not in ("rot", "box_rot") else v) for k, v in state.items()}  # metres
        units = {k: (v / mpu if k not in ("rot", "box_rot") else v) for k, v in tracked.items()}
        torch.testing.assert_close(scenario.observe(units), obs, atol=1e-5, rtol=0)
        actions = random_actor(task, g)(obs)
        obs_list, _, _, _ = env.step([actions[:, i] for i in range(task.n_agents)])
        obs = torch.stack(obs_list, 1)


def test_the_mock_lidar_agrees_with_vmas_ray_casting():
    """The navigation robots' LiDAR is computed from poses, as an overhead camera would; VMAS's own ray casting
    against the same robots gives the same distances."""
    from vmas.simulator.sensors import Lidar

    task = get_task("robot_navigation")
    env = make_env(task, 64)
    reset_episodes(env, list(range(64)))
    scenario = env.scenario
    world = env.world
    # pack the robots close together so that many rays hit something
    for i, agent in enumerate(world.agents):
        agent.set_pos(torch.tensor([0.12 * i, 0.02 * i]).repeat(64, 1) + 0.05 * torch.randn(64, 2,
                      generator=torch.Generator().manual_seed(i)), batch_index=None)
    state = scenario.world_state()
    ours = mock_lidar(state["pos"], state["rot"], scenario.agent_radius, scenario.lidar_range_units, scenario.rays)
    gaps = (state["pos"][:, :, None] - state["pos"][:, None]).norm(dim=-1) + 9 * torch.eye(3)
    apart = (gaps >= 2 * scenario.agent_radius).all(-1).all(-1)  # robots cannot overlap; VMAS's rays then disagree
    assert apart.sum() > 30
    for i, agent in enumerate(world.agents):
        lidar = Lidar(world, n_rays=scenario.rays, max_range=scenario.lidar_range_units,
                      entity_filter=lambda e: e.name.startswith("agent"))
        lidar.agent = agent
        vmas_values = scenario.lidar_range_units - lidar.measure()
        torch.testing.assert_close(ours[apart, i], vmas_values[apart], atol=1e-4, rtol=0)
    assert (ours[apart] > 0).float().mean() > 0.05  # the comparison saw hits, not only empty rays


@pytest.mark.parametrize("name", ROBOT_TASKS)
def test_robot_tasks_run_in_the_batched_rollout(name):
    task = get_task(name)
    episodes = collect(task, torch.arange(4).view(2, 2), random_actor(task, torch.Generator().manual_seed(1)))
    assert episodes.obs.shape[2] == task.horizon and (episodes.action[..., 0].abs() <= task.action_high[0] + 1e-6).all()
    assert torch.isfinite(episodes.returns).all()


@pytest.mark.slow
@pytest.mark.parametrize("name", ROBOT_TASKS)
def test_the_scripted_controllers_beat_random(name):
    """r2bc's scripted controllers for the robot tasks (the start MAPPO's experts were trained from)."""
    from r2bc.evaluate import evaluate, random_return
    from r2bc.tasks.heuristics import heuristic_actor

    task = get_task(name)
    episodes = evaluate(task, heuristic_actor(task))
    assert episodes.returns.mean() > random_return(task)[0] + 0.5
    assert episodes.success.float().mean() > 0.1
