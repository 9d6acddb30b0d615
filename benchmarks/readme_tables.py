"""Write the README's and the documentation's generated parts from their sources, or check that they agree.

    python benchmarks/readme_tables.py            # rewrite every generated block, page and figure
    python benchmarks/readme_tables.py --check    # exit 1 and name each one that differs from its source

Three kinds of generated content: the blocks of README.md and docs/**/*.md (below), the reference pages
(``GENERATED_PAGES``: every command's ``--help``, every file format from its record), and the figures a docs
page shows as ``figures/<folder>/<name>``, copied from ``results/<folder>/figures/<name>`` or
``results/<folder>/<name>`` (the site cannot reach outside docs/); a copy under docs/figures/ that no page shows
any more is removed.

A generated block sits between two comments that name its source:

    <!-- generated from results/n-scaling/summary.md, table 7 -->
    | ... the table, as the script wrote it ... |
    <!-- end generated -->

The source is a file under the repository and which part of it: ``table N`` (its N-th Markdown table, from 1),
``block N`` (its N-th fenced block, fences kept) or ``file`` (the whole file, in a fenced block). The numbers in
the README's tables are then the numbers a script wrote into results/, never copied by hand (tests/test_readme.py
fails when they disagree).
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
START = re.compile(r"^<!-- generated from (?P<path>\S+), (?P<part>table \d+|block \d+|file) -->$")
END = "<!-- end generated -->"


class TableError(ValueError):
    """A generated block that cannot be written: its source is missing, or the README's markers are broken."""


@dataclass(frozen=True)
class Block:
    path: str
    part: str
    first: int  # index of the line after the start marker
    last: int  # index of the end marker


def blocks(lines: list[str]) -> list[Block]:
    found, start = [], None
    for i, line in enumerate(lines):
        match = START.match(line.strip())
        if match:
            if start is not None:
                raise TableError(f"README line {i + 1}: a generated block starts inside the one of line "
                                 f"{start[0]}")
            start = (i + 1, match["path"], match["part"])
        elif line.strip() == END:
            if start is None:
                raise TableError(f"README line {i + 1}: '{END}' without a start")
            found.append(Block(start[1], start[2], start[0], i))
            start = None
    if start is not None:
        raise TableError(f"README line {start[0]}: the generated block from {start[1]} has no '{END}'")
    return found


def tables(text: str) -> list[list[str]]:
    """Markdown tables: runs of lines that start with '|' (outside fenced blocks)."""
    found, current, fenced = [], [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        if not fenced and line.startswith("|"):
            current.append(line.rstrip())
            continue
        if current:
            found.append(current)
            current = []
    if current:
        found.append(current)
    return found


def fenced_blocks(text: str) -> list[list[str]]:
    found, current = [], None
    for line in text.splitlines():
        if line.startswith("```"):
            if current is None:
                current = [line.rstrip()]
            else:
                current.append(line.rstrip())
                found.append(current)
                current = None
        elif current is not None:
            current.append(line.rstrip())
    return found


def content(root: Path, block: Block) -> list[str]:
    source = root / block.path
    if not source.is_file():
        raise TableError(f"{block.path} (named by a generated block at line {block.first}) does not exist")
    text = source.read_text()
    if block.part == "file":
        return ["```"] + [line.rstrip() for line in text.rstrip("\n").splitlines()] + ["```"]
    kind, n = block.part.split()
    parts = tables(text) if kind == "table" else fenced_blocks(text)
    if not 1 <= int(n) <= len(parts):
        raise TableError(f"{block.path} has {len(parts)} {kind}s; the README's block at line {block.first} "
                         f"asks for {kind} {n}")
    return parts[int(n) - 1]


def regenerate(readme: str, root: Path = ROOT) -> tuple[str, list[str]]:
    """The README with every generated block rewritten, and the blocks that changed (as 'path, part')."""
    lines = readme.splitlines()
    changed, out, at = [], [], 0
    for block in blocks(lines):
        fresh = content(root, block)
        out += lines[at:block.first]
        if lines[block.first:block.last] != fresh:
            changed.append(f"line {block.first}: {block.path}, {block.part}")
        out += fresh
        at = block.last
    out += lines[at:]
    return "\n".join(out) + ("\n" if readme.endswith("\n") else ""), changed


def pages(root: Path = ROOT) -> list[Path]:
    """Every page that may hold generated blocks: the README and the documentation's pages."""
    return [root / "README.md"] + sorted((root / "docs").rglob("*.md"))


FIGURE = re.compile(r"\]\((figures/(?P<folder>[\w.-]+)/(?P<name>[\w.-]+\.png))\)")


def figures(root: Path = ROOT) -> dict[Path, Path]:
    """docs/figures/<folder>/<name> -> its file under results/<folder>/, for every figure a docs page shows."""
    wanted = {}
    for page in sorted((root / "docs").rglob("*.md")):
        for m in FIGURE.finditer(page.read_text()):
            folder = root / "results" / m.group("folder")
            in_figures = folder / "figures" / m.group("name")  # a sweep's figures/, else the folder itself
            wanted[page.parent / m.group(1)] = in_figures if in_figures.exists() else folder / m.group("name")
    return wanted


def generated_pages(root: Path = ROOT) -> dict[Path, str]:
    import importlib.util

    spec = importlib.util.spec_from_file_location("docs_pages", Path(__file__).resolve().parent / "docs_pages.py")
    docs_pages = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(docs_pages)
    return {root / path: make() for path, make in docs_pages.GENERATED_PAGES.items()}


def check_or_write(root: Path = ROOT, write: bool = True) -> list[str]:
    """What differs from its source ('page: what'), after rewriting it when ``write``."""
    changed = []
    for page in pages(root):
        text, blocks_changed = regenerate(page.read_text(), root)
        changed += [f"{page.relative_to(root)} {line}" for line in blocks_changed]
        if write and blocks_changed:
            page.write_text(text)
    for page, text in generated_pages(root).items():
        if not page.exists() or page.read_text() != text:
            changed.append(f"{page.relative_to(root)}: generated page")
            if write:
                page.parent.mkdir(parents=True, exist_ok=True)
                page.write_text(text)
    wanted = figures(root)
    for orphan in sorted(set((root / "docs" / "figures").rglob("*.png")) - set(wanted)):
        # a copy no page shows any more (its folder is being rerun, or gone) must not outlive its source
        changed.append(f"{orphan.relative_to(root)}: figure no page shows")
        if write:
            orphan.unlink()
    for copy, source in wanted.items():
        if not source.is_file():
            raise TableError(f"{copy.relative_to(root)} is shown by a docs page, but {source.relative_to(root)} "
                             "does not exist")
        if not copy.exists() or copy.read_bytes() != source.read_bytes():
            changed.append(f"{copy.relative_to(root)}: figure")
            if write:
                copy.parent.mkdir(parents=True, exist_ok=True)
                copy.write_bytes(source.read_bytes())
    return changed


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if anything differs")
    args = parser.parse_args(argv)
    try:
        changed = check_or_write(ROOT, write=not args.check)
    except TableError as err:
        print(f"readme_tables: {err}", file=sys.stderr)
        return 2
    if args.check:
        for line in changed:
            print(f"{line} differs from its source: run python benchmarks/readme_tables.py")
        return 1 if changed else 0
    print(f"{len(changed)} part(s) rewritten" + "".join(f"\n  {line}" for line in changed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
