"""Optional extras in the tests: a module of one is imported where installed; where it is not, the test is
skipped on a developer's machine but fails under CI, which installs every extra (.ci/run) — a broken install
must not pass as a skip."""

import importlib
import os
import shutil
import sys
from pathlib import Path

import pytest


def needs(module: str):
    if os.environ.get("CI"):
        return importlib.import_module(module)
    return pytest.importorskip(module)


def tool(name: str, extra: str) -> str:
    """The path of an extra's command-line tool (``mkdocs``, ``lint-imports``), the same way."""
    found = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if found is None:
        if os.environ.get("CI"):
            pytest.fail(f"{name} is not installed: CI installs the {extra} extra (.ci/run)")
        pytest.skip(f"{name} is not installed (pip install -e '.[{extra}]')")
    return found
