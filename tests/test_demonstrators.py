import pytest
import torch

from r2bc.collect import Roles, collect
from r2bc.demonstrators import Demonstrator, DemonstratorSpec, Imperfections, Person, SimulatedPerson


class Echo(Demonstrator):
    """Answers with the first two observation entries of each agent (its position on navigation)."""

    can_relabel = True
    name = "echo"

    def act(self, obs, drives):
        return obs[..., :2] * 0.1  # small enough to stay inside the stick's range


def test_a_simulated_person_without_imperfections_is_its_demonstrator(nav, nav_demonstrator):
    assert DemonstratorSpec("expert").build(nav, nav_demonstrator.expert).can_relabel
    person = SimulatedPerson(nav_demonstrator, nav, Imperfections())
    seeds = torch.tensor([[5, 6, 7]])
    drives = torch.eye(3, dtype=torch.bool)[None]
    a = collect(nav, seeds, Roles(person, drives=drives, others=lambda o: torch.zeros(*o.shape[:-1], 2)))
    b = collect(nav, seeds, Roles(nav_demonstrator, drives=drives, others=lambda o: torch.zeros(*o.shape[:-1], 2)))
    assert torch.equal(a.obs, b.obs) and torch.equal(a.label, b.label) and not person.can_relabel


def test_reaction_delay_answers_an_earlier_state(nav):
    person = SimulatedPerson(Echo(), nav, Imperfections(reaction_delay=0.2))  # two control periods
    episodes = collect(nav, torch.tensor([[3]]), Roles(person))
    obs, action = episodes.obs[0, 0], episodes.action[0, 0]  # [T, N, O], [T, N, A]
    T = int(episodes.alive.sum())
    assert T > 20 and (action[:2] == 0).all()  # the first response comes 0.2 s after the first state
    torch.testing.assert_close(action[2:T], obs[: T - 2, :, :2] * 0.1)
    half = SimulatedPerson(Echo(), nav, Imperfections(reaction_delay=0.25))
    blended = collect(nav, torch.tensor([[3]]), Roles(half))
    o, T = blended.obs[0, 0], int(blended.alive.sum())
    torch.testing.assert_close(blended.action[0, 0, 3:T], 0.05 * o[1 : T - 2, :, :2] + 0.05 * o[: T - 3, :, :2])


def test_stick_noise_is_the_same_in_any_batch_and_live(nav, nav_demonstrator):
    """The noise is a hash of (episode key, step, agent, axis): episode 11's demonstrations are the same in a
    batch of three and alone, bitwise, which is what lets the batched rollout stand in for a live session."""
    imp = Imperfections(reaction_delay=0.25, stick_noise=0.2)
    drives = torch.tensor([[[True, False, False], [False, True, False], [False, False, True]]])
    others = lambda o: torch.zeros(*o.shape[:-1], 2)
    batch = collect(nav, torch.tensor([[10, 11, 12]]),
                    Roles(SimulatedPerson(nav_demonstrator, nav, imp), drives=drives, others=others))
    alone = collect(nav, torch.tensor([[11]]),
                    Roles(SimulatedPerson(nav_demonstrator, nav, imp), drives=drives[:, 1:2], others=others))
    kept = alone.keep[0, 0]
    assert torch.equal(batch.label[0, 1][kept], alone.label[0, 0][kept])
    clean = collect(nav, torch.tensor([[11]]), Roles(nav_demonstrator, drives=drives[:, 1:2], others=others))
    assert (alone.label[0, 0][kept] - clean.label[0, 0][kept]).abs().mean() > 0.05  # the noise is there
    assert (alone.label.abs() <= 1).all()


def test_limited_attention_holds_only_some_sticks(nav, nav_demonstrator):
    person = SimulatedPerson(nav_demonstrator, nav, Imperfections(attention=1, attention_period=1.0))
    episodes = collect(nav, torch.tensor([[4, 5]]), Roles(person))  # joint: the person drives all three
    moving = (episodes.action.abs().sum(-1) > 0)  # [S, M, T, N]
    assert (moving.sum(-1) <= 1).all()  # one stick at a time
    attended = moving[0, 0, :50].float().reshape(5, 10, 3).amax(1)  # per 1-second period
    assert (attended.sum(-1) <= 1).all() and attended.sum(0).gt(0).sum() >= 2  # and attention moves on


def test_person_gives_its_latest_input_to_the_agents_it_drives():
    person = Person(3, 2)
    person.set_input(1, torch.tensor([0.5, -0.25]))
    drives = torch.tensor([[[False, True, False]]])
    out = person.act(torch.zeros(1, 1, 3, 18), drives)
    assert out[0, 0, 1].tolist() == [0.5, -0.25] and (out[0, 0, [0, 2]] == 0).all()
    person.release()
    assert (person.act(torch.zeros(1, 1, 3, 18), drives) == 0).all()
    with pytest.raises(ValueError, match="relabelling needs a demonstrator that can label any state"):
        Roles(person, relabel=True)


def test_bad_imperfections_are_refused():
    with pytest.raises(ValueError, match="reaction_delay must be a finite number >= 0, got -1"):
        Imperfections(reaction_delay=-1)
    with pytest.raises(ValueError, match="imperfections are for a simulated person"):
        DemonstratorSpec("person", Imperfections(stick_noise=0.1))
    assert DemonstratorSpec.from_json(DemonstratorSpec("expert", Imperfections(attention=2)).to_json()) == \
        DemonstratorSpec("expert", Imperfections(attention=2))
