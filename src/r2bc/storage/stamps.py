"""Which code made a results folder: its stamp, and whether today's code would write the same one.

A results folder's ``stamp.json`` names the r2bc version, the versions of the packages its numbers depend on
(torch, VMAS, numpy), the SHA-256 of every r2bc source file its numbers are computed by — the modules a fresh
interpreter loads to import the command's *roots* (e.g. the sweep's module), read when the run starts, plus any
the run imported on the way — and, for a sweep, its profile's entry by value (compared by
r2bc.experiment.profiles.stale_profile). Presentation is left out (the
command line, the report's text and figures: they are rewritten from the numbers in seconds), and so is the
profile table (only the folder's own entry counts). ``stale`` compares a stamp with the files and packages of
today: a change to any of the code a folder's numbers came from makes it stale, whether or not the numbers would
move — rerun it and see (a rerun that gives the same numbers is the proof), or move it under
``results/archive/`` with the version that made it and why it is kept. tests/test_results_fresh.py fails on a
stale folder, so a change that moves numbers cannot land beside numbers made before it.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Optional

from r2bc.storage.files import write_json

STAMP = "stamp.json"
ARCHIVE = "archive"
IN_PROGRESS = "IN_PROGRESS.md"
"""A folder whose run has not finished holds this file (what it is, what resumes it) and no stamp yet: it
publishes no numbers (nothing in the README may cite it), so the staleness test leaves it out until it ends."""
PACKAGES = ("torch", "vmas", "numpy")
#: Modules whose changes cannot move a folder's numbers: they parse the command line or write text and pictures
#: from numbers, or hold the profile table (a folder's own profile is compared by value).
PRESENTATION = ("r2bc.cli", "r2bc.options", "r2bc.storage.stamps", "r2bc.experiment.commands",
                "r2bc.experiment.report", "r2bc.experiment.plots", "r2bc.experiment.table", "r2bc.experiment.claims",
                "r2bc.studio.study.report", "r2bc.experiment.profiles")
SOURCE_ROOT = Path(__file__).resolve().parents[1]


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


EVERY_MODULE = "every module"
"""For a script whose numbers come from r2bc commands it runs as subprocesses: all of r2bc's source counts."""


def _module_name(path: Path) -> str:
    parts = path.resolve().relative_to(SOURCE_ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_closure(roots) -> list[str]:
    """The r2bc modules a fresh interpreter loads to import ``roots``: what their code can run, whatever else
    the calling process (a command line that imports every command) happens to hold."""
    script = ("import importlib, json, sys\n"
              f"for name in {list(roots)!r}: importlib.import_module(name)\n"
              "print(json.dumps(sorted(n for n in sys.modules if n == 'r2bc' or n.startswith('r2bc.'))))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SOURCE_ROOT.parent), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300)
    if done.returncode:
        raise RuntimeError(f"importing {', '.join(roots)} failed: {done.stderr.strip().splitlines()[-1:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _loaded() -> set[str]:
    return {n for n in sys.modules if n == "r2bc" or n.startswith("r2bc.")}


def numeric_sources(modules=None) -> dict[str, str]:
    """r2bc source files (relative to the package's parent) -> their SHA-256, presentation left out: those of
    the module names ``modules``, every r2bc module this process has loaded (None), or every r2bc source file
    (EVERY_MODULE)."""
    if modules == EVERY_MODULE:
        files = sorted(SOURCE_ROOT.rglob("*.py"))
        return {str(f.resolve().relative_to(SOURCE_ROOT.parent)): _digest(f) for f in files
                if _module_name(f) not in PRESENTATION}
    names = modules if modules is not None else _loaded()
    out = {}
    for name in sorted(set(names)):
        if name in PRESENTATION:
            continue
        module = sys.modules.get(name)
        file = getattr(module, "__file__", None)
        if file is None:  # a module of another process's closure, not loaded here
            import importlib.util

            found = importlib.util.find_spec(name)
            file = found.origin if found else None
        if file and Path(file).suffix == ".py" and SOURCE_ROOT in Path(file).resolve().parents:
            out[str(Path(file).resolve().relative_to(SOURCE_ROOT.parent))] = _digest(Path(file))
    return out


class PendingStamp:
    """A stamp begun when a run starts (its sources read then) and written when its numbers are: the code a
    folder records is the code that ran, even if a file is edited while it runs. ``roots``: the modules the
    numbers are computed by (their import closure counts — a module a subprocess imports inside a function is
    not in it, so name it too; None: what this process has loaded by now);
    ``extra``: more of what made the numbers, recorded as given (a sweep's profile entry)."""

    def __init__(self, command: str, roots=None, **extra):
        self.command = command
        self.sources = {**numeric_sources(import_closure(roots) if roots is not None else None), **_script_source()}
        self.loaded = _loaded()
        self.extra = extra

    def write(self, folder: Path) -> Path:
        imported_since = numeric_sources(_loaded() - self.loaded)  # what the run imported on its way
        return write_stamp(folder, self.command, sources={**imported_since, **self.sources}, **self.extra)


class CellFolder:
    """A study made cell by cell into ``out`` (``cells/<name>.csv`` and the cell's minutes in
    ``cells/<name>.json``), resuming after a kill: ``IN_PROGRESS.md`` while it runs, the summary and the stamp
    when every cell is done (benchmarks/turns.py, benchmarks/teachers.py)."""

    def __init__(self, out: Path, roots):
        self.out = Path(out)
        self.command = script_command()
        (self.out / "cells").mkdir(parents=True, exist_ok=True)
        self.stamp = PendingStamp(self.command, roots)
        (self.out / IN_PROGRESS).write_text(f"Being made by `{self.command}`; rerun it to resume (finished cells "
                                            "are kept).\n")
        (self.out / STAMP).unlink(missing_ok=True)

    def cell(self, name: str) -> Path:
        return self.out / "cells" / f"{name}.csv"

    def run(self, names: list[str], work, describe=lambda name: "") -> float:
        """``work(name, path)`` for every cell not yet done (it writes the cell's csv at ``path``); the minutes
        of one core that every cell of ``names`` took, those of earlier runs included. A cell's minutes are this
        process's CPU time, not the clock's: a run paused (SIGSTOP) or sharing its core with others would
        otherwise count the time it waited."""
        import time

        for i, name in enumerate(names):
            if self.cell(name).exists():
                continue
            clock = time.process_time()
            print(f"[{i + 1}/{len(names)}] {name}: {describe(name)}", flush=True)
            work(name, self.cell(name))
            minutes = (time.process_time() - clock) / 60
            self.cell(name).with_suffix(".json").write_text(json.dumps({"minutes": minutes}))
            print(f"[{i + 1}/{len(names)}] {name}: {minutes:.1f} min", flush=True)
        return sum(json.loads(self.cell(n).with_suffix(".json").read_text())["minutes"] for n in names)

    def finish(self, summary: str) -> None:
        """Every cell is done: the summary, then the stamp, and the folder is no longer in progress."""
        (self.out / "summary.md").write_text(summary)
        (self.out / IN_PROGRESS).unlink()
        self.stamp.write(self.out)


def package_versions() -> dict[str, str]:
    return {p: metadata.version(p) for p in PACKAGES}


def _script_source() -> dict[str, str]:
    """The benchmark script this process runs, if it is one: its analysis counts too."""
    script = Path(sys.argv[0]).resolve() if sys.argv and sys.argv[0] else None
    benchmarks = SOURCE_ROOT.parents[1] / "benchmarks"
    if script is not None and script.suffix == ".py" and benchmarks in script.parents:
        return {f"../benchmarks/{script.relative_to(benchmarks)}": _digest(script)}
    return {}


def write_stamp(folder: Path, command: str, modules=None, sources: Optional[dict] = None, **extra) -> Path:
    """Stamp ``folder`` with the code that made it (call it once the numbers are written): ``sources`` as
    read when the run began (PendingStamp), else ``modules`` as ``numeric_sources`` takes them, read now."""
    from r2bc import __version__

    folder = Path(folder)
    sources = dict(sources) if sources is not None else {**numeric_sources(modules), **_script_source()}
    return write_json(folder / STAMP, {"r2bc_version": __version__, "command": command,
                                       "written": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                                       "packages": package_versions(), "sources": sources, **extra})


def script_command() -> str:
    """How this benchmark script was run, as a command to rerun it from the repository's root."""
    import shlex

    script = Path(sys.argv[0]).resolve()
    try:
        script = script.relative_to(SOURCE_ROOT.parents[1])
    except ValueError:
        pass
    return shlex.join(["python", str(script), *sys.argv[1:]])


def stale(folder: Path) -> Optional[str]:
    """Why ``folder``'s numbers are not what today's code would write (one line), or None when they are."""
    from r2bc import __version__

    folder = Path(folder)
    try:
        stamp = json.loads((folder / STAMP).read_text())
    except FileNotFoundError:
        return f"{folder} has no {STAMP}: no record of the code that made it"
    except json.JSONDecodeError as exc:
        return f"{folder / STAMP} is not JSON ({exc})"
    why = []
    if stamp.get("r2bc_version") != __version__:
        why.append(f"r2bc {stamp.get('r2bc_version')} made it, this is {__version__}")
    moved = [p for p, v in stamp.get("packages", {}).items() if _installed(p) != v]
    why += [f"{p} {stamp['packages'][p]} then, {_installed(p)} now" for p in moved]
    changed = [f for f, digest in stamp.get("sources", {}).items()
               if not (SOURCE_ROOT.parent / f).exists() or _digest(SOURCE_ROOT.parent / f) != digest]
    if changed:
        shown = ", ".join(changed[:4]) + (f" and {len(changed) - 4} more" if len(changed) > 4 else "")
        why.append(f"changed since: {shown}")
    if not why:
        return None
    return (f"{folder} is stale ({'; '.join(why)}): rerun `{stamp.get('command', '?')}`, or move it under "
            f"results/{ARCHIVE}/ with a note of the version that made it and why it is kept")


def _installed(package: str) -> Optional[str]:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def results_folders(root: Path) -> list[Path]:
    """The folders under ``root`` (results/) that must be fresh: every one but the archive's."""
    return sorted(p for p in Path(root).iterdir() if p.is_dir() and p.name != ARCHIVE)


def in_progress(folder: Path) -> Optional[str]:
    """What an unfinished run's folder says of itself (its IN_PROGRESS.md), or None for a finished one."""
    marker = Path(folder) / IN_PROGRESS
    if not marker.exists():
        return None
    if (Path(folder) / STAMP).exists():
        raise ValueError(f"{folder} holds both {STAMP} and {IN_PROGRESS}: a finished run removes the marker")
    return marker.read_text().strip().splitlines()[0]


def main(argv=None) -> None:
    """``python -m r2bc.storage.stamps FOLDER COMMAND``: stamp FOLDER as made by COMMAND (an r2bc command that
    writes no stamp itself, e.g. ``r2bc expert eval --out FOLDER/summary.md``) just after it ended: with the
    import closure of ``--roots`` (the modules its numbers are computed by), else every module of r2bc."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__.split("\n")[0])
    parser.add_argument("folder")
    parser.add_argument("command")
    parser.add_argument("--roots", nargs="+", help="modules the numbers are computed by (default: all of r2bc)")
    args = parser.parse_args(argv)
    print(write_stamp(Path(args.folder), args.command, import_closure(args.roots) if args.roots else EVERY_MODULE))


if __name__ == "__main__":
    main()
