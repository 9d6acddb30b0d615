"""Typed options: one dataclass per command holds its defaults and its help; the command line is made from them.

Each application owns the records of its commands (``r2bc.experiment.commands``, ``r2bc.studio.commands``,
``r2bc.robot.commands``); the groups several commands share — a task's VMAS settings, the demonstrator, the
page's server — are here. A field is an ``option(default, help, ...)``; a field whose type is another options
dataclass is a group of options on the same command line (its flags are not prefixed). ``r2bc.cli`` has tyro
read the records (a constructor rule that turns these fields into tyro's arguments) and hand back the records, so
a default is written once, in its record, and library functions take records, never parsed arguments.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from r2bc.demonstrators import DemonstratorSpec, Imperfections
from r2bc.tasks import resolve_task
from r2bc.web.pages import DEFAULT_PORT


def option(default=None, help: str = "", *, flag: Optional[str] = None, positional: bool = False,
           choices=None, metavar: Optional[str] = None, repeat: bool = False, required: bool = False,
           many: bool = False):
    """A field of an options record. ``flag``: its command-line name (default ``--field-name``);
    ``positional``: an argument without a flag; ``repeat``: the flag may be given several times (a list);
    ``many``: it takes one or more values; ``required``: the command line must give it."""
    meta = {"help": help, "flag": flag, "positional": positional, "choices": choices, "metavar": metavar,
            "repeat": repeat, "required": required, "many": many}
    if isinstance(default, (list, dict, set)):
        raise TypeError("give a tuple, not a list, as an option's default")
    return field(default=default, metadata=meta)


def group(cls, title: str = ""):
    """A field holding a group of options (another options record) under ``title`` in ``--help``."""
    return field(default_factory=cls, metadata={"group": title or (cls.__doc__ or cls.__name__).splitlines()[0]})


TASK_HELP = ("navigation, balance, buzz_wire, transport (the paper's simulated tasks), robot_navigation or "
             "block_pushing (differential-drive robots, r2bc.tasks.robots), vmas:<scenario> (any VMAS scenario, "
             "with --agents, --horizon, --scenario-arg), or a task file (.json)")


@dataclass(frozen=True)
class ScenarioOptions:
    """any VMAS scenario (--task vmas:<scenario>)"""

    agents: Optional[int] = option(None, "agents (default: the scenario's own)")
    horizon: Optional[int] = option(None, "steps per episode (default 100)")
    scenario_arg: tuple[str, ...] = option((), "a scenario kwarg (repeat for more): numbers, true/false or text",
                                 repeat=True, metavar="KEY=VALUE")
    success: Optional[str] = option(None, "done (default: VMAS's done()) or attr:<scenario attribute giving a "
                                          "bool per env>")

    def resolve(self, task: str) -> str:
        """``task`` with these settings as its canonical name (r2bc.tasks.resolve_task)."""
        return resolve_task(task, self.agents, self.horizon, tuple(self.scenario_arg), self.success)


@dataclass(frozen=True)
class DemonstratorOptions:
    """simulated person (imperfections of the expert or heuristic demonstrator)"""

    demonstrator: str = option("expert", "expert (default) or heuristic (VMAS's); with any imperfection below, "
                                         "seen through a simulated person")
    expert: Optional[str] = option(None, "expert checkpoint (.pt): the score's 1 and the expert demonstrator "
                                         "(default: the one shipped for the task)")
    accept_weak_expert: bool = option(False, "score against an expert no better than random or standing still "
                                             "(refused otherwise: the scale would be upside down)")
    reaction_delay: float = option(Imperfections.reaction_delay, "seconds from a state to the response")
    stick_noise: float = option(Imperfections.stick_noise, "std of noise on each stick axis (full = 1)")
    attention: int = option(Imperfections.attention, "joint demonstrations: sticks attended to at a time (0: all)")
    attention_period: float = option(Imperfections.attention_period, "seconds between attention shifts")
    noise_seed: int = option(Imperfections.seed, "seed of the simulated person's noise")

    def spec(self) -> DemonstratorSpec:
        return DemonstratorSpec(self.demonstrator, Imperfections(
            reaction_delay=self.reaction_delay, stick_noise=self.stick_noise, attention=self.attention,
            attention_period=self.attention_period, seed=self.noise_seed))


@dataclass(frozen=True)
class ServerOptions:
    """the page's server"""

    host: str = option("127.0.0.1", "address to listen on (0.0.0.0: reachable over the LAN, e.g. from a phone; "
                                    "a warning)")
    port: int = option(DEFAULT_PORT, "port (0: any free one)")
    open: bool = option(False, "open the page in this machine's browser")
