"""The offline study's commands — ``r2bc train``, ``sweep``, ``report``, ``eval``, ``expert train`` and
``expert eval`` — as options records (r2bc.options) and the functions that run them."""

from __future__ import annotations

import json
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from r2bc.experiment.experts import expert_table, format_expert_rows
from r2bc.experiment.report import write_report
from r2bc.experiment.run import RunConfig, run_experiment, session_run
from r2bc.experiment.score import score_policies
from r2bc.experiment.profiles import PROFILES, default_tasks, profile_record
from r2bc.experiment.sweep import ENGINES, SweepFailed, run_sweep
from r2bc.experts import expert_path, load_expert
from r2bc.experts.settings import MappoSettings
from r2bc.fit import FitSettings
from r2bc.methods import METHODS
from r2bc.options import TASK_HELP, DemonstratorOptions, ScenarioOptions, group, option
from r2bc.policies import HIDDEN
from r2bc import __version__
from r2bc.storage.files import write_json, write_text
from r2bc.tasks import TASKS, check_device, get_task, observation_size
from r2bc.turns import TURN_RULES

DEVICE_HELP = ("where VMAS simulates the episodes and the fits train: cpu (default) or cuda[:index]; the policies "
               "act and the buffers live on the CPU")
TURNS_HELP = ("who R2BC's next demonstration goes to: round-robin (Algorithm 1, default), uncertainty (the robot "
              "whose bootstrap ensemble disagrees most on the team's latest states) or weakest (the robot furthest "
              "from the expert: analysis only, a person cannot use it)")
TEACHERS_HELP = ("simulated teachers demonstrating at once, each driving its own robot in the same episode (each "
                 "its own reaction delay and noise seed); a round is ceil(N/K) episodes")
METHOD_HELP = "one or more of: " + "; ".join(f"{m.name} ({m.description})" for m in METHODS.values())


@dataclass(frozen=True)
class TrainOptions:
    """run methods on a task and write a run folder"""

    task: str = option(RunConfig.task, TASK_HELP)
    scenario: ScenarioOptions = group(ScenarioOptions)
    method: tuple[str, ...] = option(RunConfig.methods, METHOD_HELP, many=True)
    budget: Optional[int] = option(None, f"demonstration episodes per training seed, all agents together: an R2BC "
                                         f"episode demonstrates one agent, so 5 agents need 120 for 24 each "
                                         f"(default {RunConfig.budget}, or all of --demos)")
    budget_per_agent: Optional[int] = option(None, "the same, per agent (instead of --budget): N agents x this")
    seeds: int = option(RunConfig.seeds, "training seeds, run as one batch")
    eval_every: int = option(RunConfig.eval_every, "demonstrations between two evaluations")
    k: int = option(RunConfig.k, "R2BC update frequency: refit every k rounds")
    hidden: tuple[int, ...] = option(HIDDEN, "MLP hidden sizes", many=True)
    out: Optional[str] = option(None, "run folder (default runs/<task>-<methods>-b<budget>-s<seeds>)")
    quiet: bool = option(False, "no progress bars")
    device: str = option(RunConfig.device, DEVICE_HELP)
    session: Optional[str] = option(None, "a joint studio session: train jbc / dec_jbc on its recorded demonstrations",
                                    flag="--demos", metavar="SESSION")
    demonstrator: DemonstratorOptions = group(DemonstratorOptions)
    turns: str = option(RunConfig.turns, TURNS_HELP, choices=TURN_RULES)
    teachers: int = option(RunConfig.teachers, TEACHERS_HELP)


def train(options: TrainOptions) -> None:
    task, expert, budget = options.scenario.resolve(options.task), options.demonstrator.expert, options.budget
    if options.budget_per_agent is not None:
        if budget is not None:
            raise ValueError("give --budget or --budget-per-agent, not both")
        if options.budget_per_agent < 1:
            raise ValueError(f"--budget-per-agent must be >= 1, got {options.budget_per_agent}")
        budget = options.budget_per_agent * get_task(task).n_agents
    if options.session:
        session = session_run(Path(options.session))
        task, expert = session["task"], expert or session["expert"]
        budget = budget or session["budget"]
    config = RunConfig(task=task, methods=options.method, budget=budget or RunConfig.budget, seeds=options.seeds,
                       eval_every=options.eval_every, k=options.k, hidden=tuple(options.hidden), fit=FitSettings(),
                       expert=expert, demonstrator=options.demonstrator.spec(), session=options.session,
                       device=options.device, turns=options.turns, teachers=options.teachers)
    out = Path(options.out) if options.out else Path("runs") / config.default_name()
    run_experiment(config, out, progress=not options.quiet, accept_weak_expert=options.demonstrator.accept_weak_expert)


#: ``r2bc`` alone: a small R2BC against JBC and decentralized JBC on navigation that needs nothing else.
DEFAULT_JOB = TrainOptions(budget=48, seeds=2, eval_every=12)


@dataclass(frozen=True)
class SweepOptions:
    """tasks x methods x seeds x budgets (the paper's study), then the report"""

    profile: str = option("quick", "quick (a few minutes), full (the paper's protocol) or full-long (full on balance "
                                   "and transport at horizons where their episodes can be finished)",
                          choices=tuple(PROFILES))
    task: Optional[tuple[str, ...]] = option(None, "only these tasks (default: the profile's; quick and full: the "
                                                   "paper's four); " + TASK_HELP,
                                              many=True)
    scenario: ScenarioOptions = group(ScenarioOptions)
    out: Optional[str] = option(None, "folder (default results/<profile>)")
    quiet: bool = option(False, "no progress bars")
    device: str = option("cpu", DEVICE_HELP)
    engine: str = option("local", "local: each task's methods and seeds in lockstep, --jobs tasks at a time; ray: "
                                  "units (task x method) as Ray tasks on every core (the ray extra)", choices=ENGINES)
    jobs: int = option(0, "local: tasks run side by side, each in its own process (default: one per core)")
    address: Optional[str] = option(None, "ray: join this cluster (e.g. ray://head:10001 or auto); the --out folder "
                                          "must be on a filesystem every node sees")
    accept_weak_expert: bool = option(False, "score against experts no better than random or standing still")
    turns: str = option(RunConfig.turns, TURNS_HELP, choices=TURN_RULES)
    teachers: int = option(RunConfig.teachers, TEACHERS_HELP)


#: What a sweep's numbers are computed by: the sweep's module and everything it imports (r2bc.storage.stamps).
SWEEP_ROOTS = ("r2bc.experiment.sweep",)


def sweep(options: SweepOptions, argv: tuple = ()) -> None:
    """``argv``: the command line that made it, named in the report."""
    from r2bc.storage.stamps import PendingStamp

    command = shlex.join(["r2bc", *argv])
    # the code its numbers come from, read now: an edit made while it runs is not what made them
    roots = SWEEP_ROOTS + (("r2bc.experiment.ray_engine",) if options.engine == "ray" else ())
    if options.turns != RunConfig.turns or options.teachers != RunConfig.teachers:
        roots += ("r2bc.turns",)  # the workers import it to teach R2BC: its code is in the numbers
    stamp = PendingStamp(command, roots,
                         profile={"name": options.profile, "entry": profile_record(options.profile)})
    tasks = [options.scenario.resolve(t) for t in options.task] if options.task else default_tasks(options.profile)
    out = Path(options.out or f"results/{options.profile}")
    try:
        run_sweep(options.profile, out, tasks=tasks, progress=not options.quiet, engine=options.engine,
                  address=options.address, device=options.device, accept_weak_expert=options.accept_weak_expert,
                  jobs=options.jobs, turns=options.turns, teachers=options.teachers)
    except SweepFailed as exc:
        print(f"r2bc sweep: {exc}", file=sys.stderr)
        raise SystemExit(1) from None
    print(f"report: {write_report(out, command=command)}")
    stamp.write(out)  # tests/test_results_fresh.py compares it with today's code


@dataclass(frozen=True)
class DatasetExportOptions:
    """a session's or a run's demonstrations as one Minari dataset per agent"""

    source: str = option(None, "a session folder (r2bc teach) or a run folder (r2bc train)", positional=True)
    format: str = option("minari", "the dataset format", choices=("minari",))
    out: str = option(None, "the folder the datasets go to (Minari's datasets path while they are written)",
                      required=True)
    method: str = option("r2bc", "a run folder's method whose buffer to export")
    seed: int = option(0, "a run folder's training seed whose buffer to export")


def dataset_export(options: DatasetExportOptions) -> None:
    from r2bc.datasets import export_minari

    try:
        import minari  # noqa: F401
    except ImportError:
        raise SystemExit("r2bc dataset export --format minari needs Minari: pip install -c constraints.txt "
                         "-e \".[minari]\"")
    ids = export_minari(Path(options.source), Path(options.out), options.method, options.seed)
    print(f"{len(ids)} datasets in {options.out}: load one with MINARI_DATASETS_PATH={options.out} and "
          f"minari.load_dataset({ids[0]!r})" if ids else "nothing demonstrated: no dataset written")


@dataclass(frozen=True)
class ReportOptions:
    """figures and the reproduction report of a sweep folder"""

    results: str = option(None, "a sweep folder with results.csv", required=True)
    against: Optional[str] = option(None, "another sweep folder: its verdicts beside these, comparison by comparison "
                                          "(e.g. results/full for results/full-long)")


def report(options: ReportOptions) -> None:
    print(f"report: {write_report(Path(options.results), against=options.against)}")


@dataclass(frozen=True)
class EvalOptions:
    """score a session's policies (or a policy.pt) on the 50 evaluation episodes"""

    target: str = option(None, "a session folder or a policy file", positional=True)
    expert: Optional[str] = option(None, "expert checkpoint defining the score's 1 (policy files)")


def evaluate(options: EvalOptions) -> None:
    for line in score_policies(Path(options.target), options.expert):
        print(line)


@dataclass(frozen=True)
class ExpertTrainOptions:
    """train a MAPPO expert with BenchMARL"""

    task: str = option(None, TASK_HELP, required=True)
    scenario: ScenarioOptions = group(ScenarioOptions)
    mappo: MappoSettings = group(MappoSettings)
    out: Optional[str] = option(None, "checkpoint path (default: the packaged one)")
    work_dir: Optional[str] = option(None, "BenchMARL's folder (default expert_runs/<task>)")
    resume: bool = option(False, "continue from the latest BenchMARL checkpoint")
    device: str = option("cpu", "where BenchMARL collects and trains: cpu (default) or cuda")


def expert_train(options: ExpertTrainOptions) -> None:
    task = get_task(options.scenario.resolve(options.task))
    settings, device = options.mappo, check_device(options.device)
    from r2bc.experts.mappo import train_expert  # the expert extra: BenchMARL

    card = train_expert(task, settings, out=options.out, work_dir=options.work_dir, resume=options.resume,
                        device=device)
    print(json.dumps(card, indent=2))
    print(expert_verdict(card))


def expert_verdict(card: dict) -> str:
    """One line: the expert beside random, standing still and the heuristic, and whether it may be the score's 1."""
    beside = [f"random {card['random_return']:.3f}"]
    if card.get("still_return") is not None:
        beside.append(f"standing still {card['still_return']:.3f}")
    if card.get("heuristic_return") is not None:
        beside.append(f"VMAS's heuristic {card['heuristic_return']:.3f}")
    line = f"expert {card['eval_return']:.3f} on the 50 evaluation episodes; {', '.join(beside)}"
    if card.get("weak"):
        noisy, mean = card.get("validation_sampled_return"), card.get("validation_return")
        hint = (f"; MAPPO's own noisy policy returns {noisy:.3f} on the validation episodes against its mean "
                f"action's {mean:.3f}: it works through its noise, and a training with --start-std 0.2 keeps the two "
                f"close" if noisy is not None and mean is not None and noisy > mean else "")
        return (f"{line}\nWEAK EXPERT: {card['weak']}. train, teach and sweep refuse it (--accept-weak-expert to "
                f"use it anyway); train longer or tune it{hint}")
    return line + ": it beats random and standing still"


@dataclass(frozen=True)
class ExpertEvalOptions:
    """expert vs random vs heuristic on the 50 evaluation episodes"""

    task: str = option("all", "all (every named task with an expert) or one task; " + TASK_HELP)
    scenario: ScenarioOptions = group(ScenarioOptions)
    checkpoint: Optional[str] = option(None, "the expert checkpoint to score (default: the task's)")
    out: Optional[str] = option(None, "also write the table (Markdown) to this file, with the command that made "
                                      "it (the README's experts table is results/experts/summary.md)")
    update_cards: bool = option(False, "write the measured returns into each expert's card (after a change of "
                                       "r2bc or VMAS that moves them)")


def update_card(checkpoint: Path, row: dict) -> None:
    """The card's measured returns as measured now, and which r2bc measured them."""
    card_path = checkpoint.with_suffix(".json")
    card = json.loads(card_path.read_text()) if card_path.exists() else {}
    card.update(eval_return=row["expert"], eval_success=row["expert_success"], random_return=row["random"],
                random_success=row["random_success"], still_return=row["still"], heuristic_return=row["heuristic"],
                measured_by_r2bc=__version__)
    write_json(card_path, card)


def expert_eval(options: ExpertEvalOptions) -> None:
    names = list(TASKS) if options.task == "all" else [options.scenario.resolve(options.task)]
    if options.checkpoint and len(names) > 1:
        raise ValueError("--checkpoint scores one checkpoint: give its --task too")
    rows = []
    for name in names:
        task = get_task(name)
        if options.task == "all" and not expert_path(task).exists():
            print(f"{name}: no shipped expert; train one with `r2bc expert train --task {name}`", file=sys.stderr)
            continue
        checkpoint = Path(options.checkpoint) if options.checkpoint else expert_path(task)
        expert = load_expert(task, checkpoint, obs_dim=observation_size(task))
        rows.append(expert_table(task, expert, checkpoint))
        if options.update_cards:
            update_card(checkpoint, rows[-1])
    table = format_expert_rows(rows)
    print(table)
    if options.out:
        write_text(Path(options.out), f"{table}\n\nWritten by `{shlex.join(['r2bc', *sys.argv[1:]])}`.\n")
