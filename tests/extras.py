"""Optional extras in the tests: a module of one is imported where installed; where it is not, the test is
skipped on a developer's machine but fails under CI, which installs every extra (.ci/run) — a broken install
must not pass as a skip."""

import importlib
import os

import pytest


def needs(module: str):
    if os.environ.get("CI"):
        return importlib.import_module(module)
    return pytest.importorskip(module)
