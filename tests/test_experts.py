import pytest
from r2bc.testing.extras import needs
import torch

from r2bc.evaluate import evaluate, random_return
from r2bc.experiment.run import RunConfig, run_experiment
from r2bc.experts import Expert, expert_card, expert_path, load_expert
from r2bc.tasks import TASKS, get_task

SHIPPED = [n for n in TASKS if expert_path(get_task(n)).exists()]

from conftest import obs_dim


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_expert_beats_random_by_a_clear_margin(name):
    task = get_task(name)
    expert = load_expert(task, obs_dim=obs_dim(task))
    expert_ret = evaluate(task, expert).returns.mean().item()
    rand_ret, _ = random_return(task)
    card = expert_card(task)
    # the card tells the truth, to within what float-level kernel differences between CPUs do to the mean of
    # contact-rich episodes (block pushing's card: 24.735 measured on one 2-core machine, 24.479 on an AMD EPYC)
    assert expert_ret == pytest.approx(card["eval_return"], abs=max(1e-3, 0.02 * abs(card["eval_return"])))
    margin = 0.5 * max(abs(rand_ret), 1.0) if name != "transport" else 3.0
    assert expert_ret > rand_ret + margin, (expert_ret, rand_ret)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n, t in TASKS.items() if t.has_heuristic])
def test_shipped_expert_beats_vmas_heuristic(name):
    from r2bc.tasks.heuristics import heuristic_actor

    task = get_task(name)
    expert_ret = evaluate(task, load_expert(task)).returns.mean().item()
    heuristic_ret = evaluate(task, heuristic_actor(task)).returns.mean().item()
    assert expert_ret > heuristic_ret, (expert_ret, heuristic_ret)


def test_expert_of_the_wrong_size_is_refused(tmp_path, nav):
    path = tmp_path / "other.pt"
    Expert(16, 2, [8]).save(path, get_task("balance"))
    with pytest.raises(ValueError, match="observations of size 16, but task 'navigation' has 18"):
        load_expert(nav, path, obs_dim=18)
    with pytest.raises(ValueError, match="observations of size 16"):
        run_experiment(RunConfig(budget=3, seeds=1, expert=str(path)), tmp_path / "run", progress=False)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable r2bc expert"):
        load_expert(nav, tmp_path / "junk.pt")


@pytest.mark.parametrize("name", ["navigation", "robot_navigation"])
def test_exported_actor_acts_like_benchmarl_policy(name, tmp_path):
    """The plain-torch expert gives BenchMARL's deterministic MAPPO action exactly, also where the actions are
    bounded otherwise than [-1, 1] (the robots' velocities)."""
    needs("benchmarl")
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from r2bc.experts.mappo import build_experiment, export_actor
    from r2bc.experts.settings import MappoSettings

    task = get_task(name)
    settings = MappoSettings(frames=6000, hidden=(32, 32))
    experiment = build_experiment(task, settings, tmp_path, callbacks=[])
    policy = experiment.group_policies["agents"]
    with torch.no_grad():
        for p in policy.parameters():
            p.mul_(3.0)  # push the Gaussian's mean into tanh's curved part
    O = obs_dim(task)
    obs = torch.randn(7, 3, O)
    td = TensorDict({"agents": TensorDict({"observation": obs}, batch_size=[7, 3])}, batch_size=[7])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = policy(td)["agents", "action"]
    torch.testing.assert_close(export_actor(experiment, task, settings.hidden)(obs), expected)


def test_expert_loaded_into_benchmarl_actor_exports_back_unchanged(nav, tmp_path):
    """--init-from and --init-from-heuristic start MAPPO's actor from an r2bc expert: the round trip is exact."""
    needs("benchmarl")
    from r2bc.experts.mappo import _load_actor, build_experiment, export_actor
    from r2bc.experts.settings import MappoSettings

    settings = MappoSettings(frames=6000, hidden=(32, 32))
    experiment = build_experiment(nav, settings, tmp_path, callbacks=[])
    start = Expert(18, 2, [32, 32])
    _load_actor(experiment, nav, start, init_std=0.2)
    obs = torch.randn(5, 3, 18)
    torch.testing.assert_close(export_actor(experiment, nav, settings.hidden)(obs), start(obs))


def test_the_sampled_expert_draws_from_benchmarls_policy_and_the_start_scale_is_set(nav, tmp_path):
    """Expert.sampled is the policy MAPPO collects with (TanhNormal around the mean action, BenchMARL's scale),
    and --start-std sets that scale for a training from scratch."""
    needs("benchmarl")
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from r2bc.experts.mappo import build_experiment, export_actor, set_exploration
    from r2bc.experts.settings import MappoSettings

    settings = MappoSettings(frames=6000, hidden=(32, 32))
    experiment = build_experiment(nav, settings, tmp_path, callbacks=[])
    policy = experiment.group_policies["agents"]
    with torch.no_grad():
        for p in policy.parameters():
            p.mul_(3.0)
    obs = torch.randn(4, 3, 18).repeat(2000, 1, 1)  # 2000 draws for each of 4 x 3 observations
    td = TensorDict({"agents": TensorDict({"observation": obs}, batch_size=[8000, 3])}, batch_size=[8000])
    torch.manual_seed(0)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        theirs = policy(td)["agents", "action"].view(2000, 4, 3, 2)
    ours = export_actor(experiment, nav, settings.hidden).sampled(torch.Generator().manual_seed(0))(obs)
    ours = ours.view(2000, 4, 3, 2)
    torch.testing.assert_close(ours.mean(0), theirs.mean(0), atol=0.05, rtol=0)
    torch.testing.assert_close(ours.std(0), theirs.std(0), atol=0.05, rtol=0)
    set_exploration(experiment, nav, 0.3)
    net = export_actor(experiment, nav, settings.hidden).net
    pre = net(torch.randn(50, 18))[..., 2:]
    scale = torch.nn.functional.softplus(pre + torch.log(torch.expm1(torch.tensor(1.0))))
    torch.testing.assert_close(scale, torch.full_like(scale, 0.3))


def _weak_expert(tmp_path, nav):
    """An 'expert' that drives every agent hard toward +x whatever it sees: worse than standing still."""
    expert = Expert(obs_dim(nav), nav.action_dim, [8])
    with torch.no_grad():
        for p in expert.net.parameters():
            p.zero_()
        expert.net[-1].bias[:2] = torch.tensor([5.0, 0.0])  # loc; the scale stays 0
    path = tmp_path / "weak.pt"
    expert.save(path, nav)
    return path


def test_an_expert_no_better_than_random_or_standing_still_is_refused_with_one_line(tmp_path, nav, capsys):
    from r2bc.cli import main
    from r2bc.evaluate import reference

    path = _weak_expert(tmp_path, nav)
    ref = reference(nav, load_expert(nav, path))
    assert ref.weak_expert() and "standing still" in ref.weak_expert()
    args = ["train", "--method", "r2bc", "--budget", "3", "--seeds", "1", "--eval-every", "3", "--hidden", "8",
            "--expert", str(path), "--out", str(tmp_path / "run"), "--quiet"]
    assert main(args) == 2
    out, err = capsys.readouterr()
    assert err.startswith("r2bc: error: navigation: the expert returns") and err.count("\n") == 1, err
    assert "--accept-weak-expert" in err and "1 = expert" not in out
    assert not (tmp_path / "run").exists()  # refused before the folder began
    assert main(args + ["--accept-weak-expert"]) == 0
    assert (tmp_path / "run" / "reference.json").exists()
    assert main(["teach", "--demonstrator", "expert", "--speed", "max", "--expert", str(path),
                 "--session", str(tmp_path / "session")]) == 2  # the studio refuses it too (measured: no card)
    assert "the expert returns" in capsys.readouterr().err and not (tmp_path / "session").exists()


def test_expert_train_ends_with_the_expert_beside_random_still_and_the_heuristic():
    from r2bc.experiment.commands import expert_verdict

    card = {"eval_return": -431.4, "random_return": -46.7, "still_return": 0.0, "heuristic_return": None,
            "weak": "the expert returns -431.400 ..."}
    line = expert_verdict(card)
    assert "random -46.700, standing still 0.000" in line and "WEAK EXPERT" in line and "refuse" in line
    good = expert_verdict({"eval_return": 0.95, "random_return": -0.64, "still_return": -0.1,
                           "heuristic_return": 0.5, "weak": None})
    assert good.endswith("it beats random and standing still") and "VMAS's heuristic 0.500" in good
    noisy = expert_verdict({**card, "validation_return": -3.26, "validation_sampled_return": 0.80})
    assert "noisy policy returns 0.800" in noisy and "--start-std 0.2" in noisy and "start-std" not in line


@pytest.mark.parametrize("name", ["vmas:diff_drive", "vmas:kinematic_bicycle"])
def test_an_expert_of_agents_that_differ_acts_like_each_benchmarl_group(name, tmp_path):
    """Agents that differ are one BenchMARL group each (its own actor, its own action size and bounds): the
    exported expert gives each group's deterministic MAPPO action, padded to the widest agent's with zeros."""
    needs("benchmarl")
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from r2bc.experts.mappo import _groups, build_experiment, export_actor
    from r2bc.experts.settings import MappoSettings

    task = get_task(name)
    settings = MappoSettings(frames=6000, hidden=(32, 32))
    experiment = build_experiment(task, settings, tmp_path, callbacks=[])
    groups = _groups(experiment, task)
    assert sorted(a for _, agents in groups for a in agents) == [0, 1] and len(groups) == 2
    obs = torch.randn(7, task.n_agents, obs_dim(task))
    expected = torch.zeros(7, task.n_agents, task.action_dim)
    for group, agents in groups:
        policy = experiment.group_policies[group]
        with torch.no_grad():
            for p in policy.parameters():
                p.mul_(3.0)  # push the Gaussian's mean into tanh's curved part
        td = TensorDict({group: TensorDict({"observation": obs[:, agents]}, batch_size=[7, len(agents)])},
                        batch_size=[7])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            action = policy(td)[group, "action"]
        expected[:, agents, : action.shape[-1]] = action
    exported = export_actor(experiment, task, settings.hidden)
    torch.testing.assert_close(exported(obs), expected)
    assert (exported(obs)[:, 0, 2] == 0).all() and exported(obs)[:, 0, 1].abs().max() <= task.bounds.high[0, 1]


@pytest.mark.parametrize("name", ["navigation", "transport", "buzz_wire", "block_pushing"])
def test_the_experts_labels_for_many_seeds_at_once_are_each_seeds_alone_bitwise(name):
    """Expert.per_group (every training seed's rows in one batched call) must give each seed's labels as a call
    on that seed alone gives them, for any number of seeds and episodes (one episode's are its own in a batch of
    many), wherever the observations start in memory (a request's are a slice of the VMAS batch's): the lockstep
    engine relies on it."""
    task = get_task(name)
    expert = load_expert(task)
    torch.manual_seed(0)
    for seeds, episodes in [(1, 1), (2, 1), (3, 1), (4, 3), (10, 50)]:
        obs = torch.randn(seeds, episodes, task.n_agents, obs_dim(task))
        alone = torch.cat([expert(obs[s : s + 1]) for s in range(seeds)])
        assert torch.equal(expert.per_group(obs), alone)
        assert torch.equal(expert.per_group(obs[:, :1]), alone[:, :1])  # an episode alone: a live session's
        for offset in range(1, 8):  # the same observations at every float offset from an aligned start
            shifted = torch.zeros(offset + obs.numel())[offset:].view_as(obs).copy_(obs)
            assert torch.equal(expert.per_group(shifted), alone), f"{seeds} seeds, {episodes} episodes, {offset}"


@pytest.mark.parametrize("name", ["navigation", "balance", "transport", "buzz_wire", "block_pushing"])
def test_the_expert_labels_only_the_agents_it_drives_bitwise_what_all_rows_give(name):
    """ExpertDemonstrator computes the rows it drives only (R2BC: one agent of N per episode; any mask, a seed
    driving fewer than another), each bitwise its label when every row is computed: the saving moves no number."""
    from r2bc.demonstrators import ExpertDemonstrator

    task = get_task(name)
    demonstrator = ExpertDemonstrator(load_expert(task))
    N, g = task.n_agents, torch.Generator().manual_seed(1)
    for seeds, episodes in [(1, 1), (2, 3), (10, 3), (10, 12), (3, 50)]:
        obs = torch.randn(seeds, episodes, N, obs_dim(task), generator=g)
        full = demonstrator.act(obs, torch.ones(seeds, episodes, N, dtype=torch.bool))
        one = torch.arange(N)[None, None, :] == torch.randint(0, N, (seeds, episodes, 1), generator=g)
        ragged = torch.rand(seeds, episodes, N, generator=g) < 0.4
        for drives in (one, ragged, torch.zeros_like(one)):
            got = demonstrator.act(obs, drives)
            assert torch.equal(got[drives], full[drives]), (seeds, episodes)
            assert (got[~drives] == 0).all()


def test_the_experts_kept_weight_copies_follow_its_weights(nav):
    """per_group keeps each layer's [in, out] copy; a change to the weights (in place, or a loaded state) must
    reach the actions."""
    expert = Expert(obs_dim(nav), 2, [8])
    obs = torch.randn(2, 1, nav.n_agents, obs_dim(nav))
    before = expert.per_group(obs)
    with torch.no_grad():
        expert.net[0].weight.mul_(-1)
    assert not torch.equal(expert.per_group(obs), before)
    assert torch.equal(expert.per_group(obs), expert(obs))
    other = Expert(obs_dim(nav), 2, [8])
    other.net.load_state_dict(expert.net.state_dict())
    assert torch.equal(other.per_group(obs), expert.per_group(obs))


def test_expert_train_refuses_to_overwrite_a_training_and_says_how_to_resume_it(tmp_path, capsys, monkeypatch):
    """A plain rerun on a work folder that holds a training refuses with one line (it would rewrite
    validation.csv and the best checkpoint); an interrupted training says to add --resume."""
    needs("benchmarl")
    import r2bc.experts.mappo as mappo
    from r2bc.cli import main

    work = tmp_path / "work"
    (work / "navigation_run" / "checkpoints").mkdir(parents=True)
    (work / "navigation_run" / "checkpoints" / "checkpoint_6000.pt").write_bytes(b"")
    (work / "validation.csv").write_text("frames,seconds\n6000,1.0\n")
    args = ["expert", "train", "--task", "navigation", "--frames", "6000", "--work-dir", str(work),
            "--out", str(tmp_path / "expert.pt")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "holds a training already" in err and "--resume" in err and len(err.strip().splitlines()) == 1
    assert (work / "validation.csv").read_text() == "frames,seconds\n6000,1.0\n" and not (tmp_path / "expert.pt").exists()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(mappo, "train_expert", interrupted)
    assert main(args + ["--resume"]) == 130
    assert "rerun the same command with --resume" in capsys.readouterr().err


def test_a_task_where_standing_still_scores_near_the_expert_is_said_in_one_line(capsys):
    """Buzz wire: standing still 0.90 of the expert (random's collisions set the 0): teach says so; navigation's
    0.44 does not."""
    from r2bc.evaluate import saturation_note
    from r2bc.studio.commands import check_expert
    from r2bc.tasks import get_task

    check_expert(get_task("buzz_wire"), None, False)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "buzz_wire: standing still already scores 0.90" in err, err
    check_expert(get_task("navigation"), None, False)
    assert capsys.readouterr().err == ""
    assert saturation_note("t", expert=1.0, random=0.0, still=0.79) is None
    assert "scores 0.80" in saturation_note("t", expert=1.0, random=0.0, still=0.8)
    assert saturation_note("t", expert=1.0, random=1.0, still=1.0) is None  # no scale at all: said elsewhere
