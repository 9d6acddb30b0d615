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

Each command is an options record of its application (r2bc.options); its parser is made from the record's
fields — defaults, help, groups — and the parsed arguments become the record again.
"""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import faulthandler
import logging
import os
import signal
import sys
import typing
from typing import Callable, Optional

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


def _unwrap(hint) -> tuple[type, bool]:
    """A field's type without Optional: (type, is_a_tuple_of_that_type)."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) is typing.Union and len(args) == 1:
        hint = args[0]
    if typing.get_origin(hint) is tuple:
        element = typing.get_args(hint)[0] if typing.get_args(hint) else str
        return element, True
    return hint, False


def add_options(parser: argparse.ArgumentParser, cls, dest: str = "", container=None) -> None:
    """Arguments for every field of the options record ``cls`` (groups for nested records)."""
    hints = typing.get_type_hints(cls)
    container = container or parser
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if "group" in meta:
            add_options(parser, hints[f.name], f"{dest}{f.name}.", parser.add_argument_group(meta["group"]))
            continue
        if "help" not in meta:  # a setting of the record that is not an option (r2bc.options.option)
            continue
        kind, many = _unwrap(hints[f.name])
        help_text = meta.get("help", "")
        kwargs = {"help": help_text, "dest": f"{dest}{f.name}"}
        if meta.get("choices"):
            kwargs["choices"] = meta["choices"]
        if not meta.get("positional") and kind is not bool and not meta.get("choices"):
            kwargs["metavar"] = meta.get("metavar") or f.name.upper()
        if kind is bool:
            kwargs.update(action="store_true", default=f.default)
        else:
            kwargs.update(type=kind, default=list(f.default) if isinstance(f.default, tuple) else f.default)
            if many and meta.get("repeat"):
                kwargs["action"] = "append"
            elif many:
                kwargs["nargs"] = "+"
            if f.default not in (None, (), "") and "default" not in help_text and not kwargs.get("action"):
                shown = " ".join(map(str, f.default)) if isinstance(f.default, tuple) else f.default
                kwargs["help"] = f"{help_text} (default {shown})"
        if meta.get("positional"):
            kwargs.pop("dest")
            container.add_argument(f"{dest}{f.name}", **kwargs)
        else:
            flag = meta.get("flag") or "--" + f.name.replace("_", "-")
            container.add_argument(flag, required=meta.get("required", False), **kwargs)


def to_options(cls, values: dict, dest: str = ""):
    """The parsed arguments (``vars(namespace)``) back as the record ``cls``."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if "group" in f.metadata:
            kwargs[f.name] = to_options(hints[f.name], values, f"{dest}{f.name}.")
        elif "help" in f.metadata:
            value = values[f"{dest}{f.name}"]
            kwargs[f.name] = tuple(value) if isinstance(value, list) else value
    return cls(**kwargs)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="r2bc", description="Round-Robin Behavior Cloning on VMAS tasks.")
    sub = parser.add_subparsers(dest="command")
    nested: dict[str, argparse._SubParsersAction] = {}
    for name, (cls, _) in COMMANDS.items():
        top, _, rest = name.partition(" ")
        where = sub
        if rest:
            if top not in nested:
                nested[top] = sub.add_parser(top, help=SUMMARY[top]).add_subparsers(dest=f"{top}_command",
                                                                                     required=True)
            where = nested[top]
        command = where.add_parser(rest or top, help=_summary(cls))
        command.set_defaults(command_name=name)
        add_options(command, cls)
    return parser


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
    args = build_parser().parse_args(argv)
    command = args.command_name if args.command is not None else None
    if as_program and command not in INTERACTIVE:
        run_as_batch_work()
    return command, _run(args, argv)


def _run(args, argv: list[str]) -> int:
    try:
        with signals_interrupt():  # SIGTERM and SIGHUP stop a command as Ctrl-C does: its finally blocks run
            if args.command is None:  # the default job: small, meaningful, needs nothing else
                experiment.train(experiment.DEFAULT_JOB)
                return 0
            cls, run = COMMANDS[args.command_name]
            options = to_options(cls, vars(args))
            if cls is experiment.SweepOptions:
                run(options, tuple(argv))  # the report names the command that made it
            else:
                run(options)
    except (ValueError, FileNotFoundError) as exc:
        print(f"r2bc: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as stop:
        command = getattr(args, "command_name", None)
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
