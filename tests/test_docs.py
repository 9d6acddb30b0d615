"""The documentation site builds with no broken link, and its Python API example runs as written."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from r2bc.testing.extras import tool

ROOT = Path(__file__).resolve().parents[1]


def test_the_site_builds_strict(tmp_path):
    """--strict: a link to a page or an anchor that does not exist, or a page outside the nav, fails."""
    done = subprocess.run([tool("mkdocs", "docs"), "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    for page in ("index.html", "reference/cli/index.html", "reference/formats/index.html", "api/index.html"):
        assert (tmp_path / "site" / page).exists(), page


def test_every_command_has_its_reference_section():
    from r2bc.cli import COMMANDS

    reference = (ROOT / "docs" / "reference" / "cli.md").read_text()
    missing = [name for name in COMMANDS if f"## `r2bc {name}`" not in reference]
    assert not missing, f"docs/reference/cli.md lacks {missing}: run python benchmarks/readme_tables.py"


@pytest.mark.slow
def test_the_python_api_example_runs_as_written(tmp_path):
    example = re.search(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.S).group(1)
    (tmp_path / "example.py").write_text(example)
    done = subprocess.run([sys.executable, "example.py"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert re.search(r"r2bc\s+6\s+-?\d", done.stdout) and re.search(r"jbc\s+6\s+-?\d", done.stdout)
    assert "Results: `api-example/results.csv`" in done.stdout
    assert (tmp_path / "api-example" / "report.md").exists()
    assert (tmp_path / "api-example" / "session" / "manifest.jsonl").exists()
