"""The ``r2bc`` command: the only module that knows about the command line, and nothing imports it.

    r2bc                                   the default: a small R2BC vs JBC comparison on navigation
    r2bc train --task T --method M ...     one experiment into a run folder (resumes if the folder exists)
    r2bc teach --task T --session DIR      the teaching studio: a person teaches the team in the browser
    r2bc eval DIR                          score a session's policies on the 50 evaluation episodes
    r2bc sweep / report                    the paper's study and its reproduction report
    r2bc export / deploy                   policies to robots, and running them there
    r2bc expert train / eval               synthetic experts (MAPPO)
    r2bc dataset export DIR --format minari  demonstrations as one Minari dataset per agent
    r2bc study run / simulate / report     a user study of teaching conditions: people, or simulated participants

Each command is an options record of its application (r2bc.options); tyro makes its command line from the
record's fields — defaults, help, groups — and gives back the record.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import faulthandler
import io
import logging
import os
import signal
import sys
import typing
from typing import Annotated, Callable, Optional

import tyro
from tyro.constructors import ConstructorRegistry, StructConstructorSpec, StructFieldSpec

from r2bc.experiment import commands as experiment
from r2bc.processes import run_as_batch_work, set_threads, signals_interrupt, stop_reason
from r2bc.robot import commands as robot
from r2bc.studio import commands as studio
from r2bc.studio.study import commands as study

#: command -> (its options record, what runs it); "expert train" is a subcommand of "expert"
COMMANDS: dict[str, tuple[type, Callable]] = {
    "train": (experiment.TrainOptions, experiment.train),
    "teach": (studio.TeachOptions, studio.run_teach),
    "export": (robot.ExportOptions, robot.run_export),
    "deploy": (robot.DeployOptions, robot.run_deploy),
    "eval": (experiment.EvalOptions, experiment.evaluate),
    "sweep": (experiment.SweepOptions, experiment.sweep),
    "report": (experiment.ReportOptions, experiment.report),
    "expert train": (experiment.ExpertTrainOptions, experiment.expert_train),
    "expert eval": (experiment.ExpertEvalOptions, experiment.expert_eval),
    "dataset export": (experiment.DatasetExportOptions, experiment.dataset_export),
    "study run": (study.StudyRunOptions, study.run_study),
    "study simulate": (study.StudySimulateOptions, study.run_simulate),
    "study report": (study.StudyReportOptions, study.run_report),
}
SUMMARY = {"expert": "synthetic experts (MAPPO)", "dataset": "demonstrations in other formats (Minari)", "study": "a user study of teaching conditions (the paper's future work)"}


def _summary(cls) -> str:
    return (cls.__doc__ or "").strip().splitlines()[0]


def _record_fields(info):
    """tyro's reading of an options record (r2bc.options): each ``option`` field is a flag with its help, name,
    metavar and kind; a ``group`` field is a group of flags without a prefix; any other field keeps its value."""
    cls = info.type
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)
            and any("help" in f.metadata or "group" in f.metadata for f in dataclasses.fields(cls))):
        return None
    hints = typing.get_type_hints(cls, include_extras=True)
    given = info.default if isinstance(info.default, cls) else None
    fields, one_or_more = [], []
    for f in dataclasses.fields(cls):
        meta, hint = f.metadata, hints[f.name]
        default = getattr(given, f.name) if given is not None else (
            f.default_factory() if f.default is dataclasses.MISSING else f.default)
        if "group" in meta:
            hint = Annotated[hint, tyro.conf.OmitArgPrefixes, tyro.conf.arg(help=meta["group"])]
        elif "help" not in meta:  # a setting of the record that is not an option: not on the command line
            hint = Annotated[hint, tyro.conf.Suppress]
        else:
            kind, many = _unwrap(hint)
            if default is None:
                hint = Optional[hint]  # a record's "not given" (e.g. `plan: str = option(None, ...)`)
            if meta.get("choices"):
                kind = typing.Literal[tuple(meta["choices"])]
                hint = tuple[kind, ...] if many else kind
            shown_default = default not in (None, (), "") and "default" not in meta["help"]
            markers = [tyro.conf.Positional] if meta.get("positional") else []
            if meta.get("repeat"):
                markers.append(tyro.conf.UseAppendAction)
            elif many and default:  # nargs="+": a flag given must bring values (one with no default may be empty)
                one_or_more.append(f.name)
            hint = Annotated[(hint, *markers, tyro.conf.arg(
                name=(meta.get("flag") or "").lstrip("-") or None, help=meta["help"],
                metavar=None if kind is bool or meta.get("choices") else meta.get("metavar") or f.name.upper(),
                help_behavior_hint=None if (shown_default and kind is not bool) or meta.get("repeat") else ""))]
            if meta.get("positional") or meta.get("required"):
                default = tyro.MISSING
        fields.append(StructFieldSpec(name=f.name, type=hint, default=default))

    def instantiate(**values):
        empty = [name for name in one_or_more if values.get(name) == ()]
        if empty:
            raise RefusedOptions(f"--{empty[0].replace('_', '-')} needs at least one value")
        try:
            return cls(**values)
        except ValueError as exc:  # the record's own check: one line, as every other error of a command
            raise RefusedOptions(str(exc)) from None

    return StructConstructorSpec(instantiate=instantiate, fields=tuple(fields))


def _unwrap(hint) -> tuple[type, bool]:
    """A field's type without Optional: (type, is_a_tuple_of_that_type)."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) is typing.Union and len(args) == 1:
        hint = args[0]
    if typing.get_origin(hint) is tuple:
        element = typing.get_args(hint)[0] if typing.get_args(hint) else str
        return element, True
    return hint, False


class RefusedOptions(Exception):
    """A record refused the values the command line gave it (not a ValueError: tyro would box it as its own)."""


REGISTRY = ConstructorRegistry()
REGISTRY.struct_rule(_record_fields)


def command_line():
    """Every command of ``COMMANDS`` as tyro subcommands (``expert train`` under ``expert``), each made from its
    record."""
    from tyro.extras import SubcommandApp

    app, groups = SubcommandApp(), {}
    for name, (cls, _) in COMMANDS.items():
        top, _, rest = name.partition(" ")
        if rest and top not in groups:
            groups[top] = SubcommandApp()
            app.command(groups[top], name=top, help=SUMMARY[top])
        (groups[top] if rest else app).command(cls, name=rest or top, help=_summary(cls))
    return app


def _default_job() -> str:
    base, job = experiment.TrainOptions(), experiment.DEFAULT_JOB
    return " ".join(f"--{f.name.replace('_', '-')} {getattr(job, f.name)}" for f in dataclasses.fields(job)
                    if getattr(job, f.name) != getattr(base, f.name))


DESCRIPTION = ("Round-Robin Behavior Cloning on VMAS tasks. With no command, r2bc runs the default job: "
               f"r2bc train {_default_job()}.")


def parse(argv: list[str]) -> tuple[Optional[str], Optional[object]]:
    """(the command's name, its options record) for a command line; (None, None) for ``r2bc`` alone, the
    default job. Bad input exits with status 2 and tyro's message, as ``--help`` exits with 0."""
    if not argv:
        return None, None
    try:
        record = command_line().cli(args=argv, prog="r2bc", description=DESCRIPTION,
                                    registry=REGISTRY, config=(tyro.conf.FlagCreatePairsOff,))
    except RefusedOptions as exc:
        raise ValueError(str(exc)) from None
    return next(name for name, (cls, _) in COMMANDS.items() if type(record) is cls), record


def help_of(command: str) -> str:
    """What ``r2bc COMMAND --help`` prints (``COLUMNS`` sets its width)."""
    shown = io.StringIO()
    with contextlib.redirect_stdout(shown), contextlib.suppress(SystemExit):
        parse([*command.split(), "--help"])
    return "\n".join(line.rstrip() for line in shown.getvalue().splitlines()) + "\n"


#: The commands a person works with live (a page, robots): they keep the default priority, every other command
#: is batch work and runs below it (r2bc.processes.run_as_batch_work); and once their own cleanup is done they
#: leave without the interpreter's teardown, which with torch loaded takes up to 1.5 s on a busy 2-core machine.
INTERACTIVE = {"teach", "deploy"}
#: A deployment drives real robots from where they stand now: a rerun starts a new one, it does not resume.
NOT_RESUMABLE = {"deploy", "export"}
#: How an interrupted command continues, where that is not by running it again as it was.
RESUME_HINTS = {"expert train": "; rerun the same command with --resume to continue from its latest checkpoint"}


def ignore_stop_signals() -> None:
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)


def _end_children() -> None:
    """At exit, before multiprocessing waits for its children (it joins them without a timeout): end any worker
    still running — one whose close did not run waits on its parent, so the two would wait on each other."""
    import multiprocessing

    for child in multiprocessing.active_children():
        child.terminate()
    for child in multiprocessing.active_children():
        child.join(timeout=5)


def main(argv: Optional[list[str]] = None) -> int:
    as_program = argv is None  # not a test calling main([...]) in its own process
    if as_program:
        import multiprocessing.util  # noqa: F401  (its exit handler first: atexit runs ours, registered after, before it)

        atexit.register(_end_children)
    command, code = run_command(sys.argv[1:] if as_program else list(argv), as_program)
    if as_program and command in INTERACTIVE:
        ignore_stop_signals()  # done: a late Ctrl-C changes nothing now
        _end_children()  # what exiting would do (the workers end with this process; logs flushed), then go: a
        logging.shutdown()  # server's threads may still hold locks an orderly interpreter exit would wait on
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def run_command(argv: list[str], as_program: bool = False) -> tuple[Optional[str], int]:
    """(the command's name, its exit status); ``as_program``: batch commands lower this process's priority."""
    set_threads()
    if as_program and hasattr(signal, "SIGUSR1"):  # `kill -USR1 <pid>`: where every thread is, on stderr (a hang)
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        command, options = parse(argv)
    except ValueError as exc:  # a record refused its values
        print(f"r2bc: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return None, 2
    if as_program and command not in INTERACTIVE:
        run_as_batch_work()
    return command, _run(command, options, argv)


def _run(command: Optional[str], options, argv: list[str]) -> int:
    try:
        with signals_interrupt():  # SIGTERM and SIGHUP stop a command as Ctrl-C does: its finally blocks run
            if command is None:  # the default job: small, meaningful, needs nothing else
                experiment.train(experiment.DEFAULT_JOB)
                return 0
            cls, run = COMMANDS[command]
            if cls is experiment.SweepOptions:
                run(options, tuple(argv))  # the report names the command that made it
            else:
                run(options)
    except (ValueError, FileNotFoundError) as exc:
        print(f"r2bc: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as stop:
        if command in INTERACTIVE:  # it stops already: a second signal must not cut its goodbye short
            ignore_stop_signals()   # with a traceback
        name = stop_reason(stop)
        why = f" ({name})" if name else ""
        resume = "" if command in NOT_RESUMABLE else RESUME_HINTS.get(command, "; rerun the same command to resume")
        print(f"\nr2bc: interrupted{why}{resume}", file=sys.stderr)
        return 128 + (signal.Signals[name].value if name in signal.Signals.__members__ else signal.SIGINT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
