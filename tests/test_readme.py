"""The README's result tables are the files the scripts wrote (benchmarks/readme_tables.py)."""

import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
spec = importlib.util.spec_from_file_location("readme_tables", ROOT / "benchmarks" / "readme_tables.py")
readme_tables = sys.modules["readme_tables"] = importlib.util.module_from_spec(spec)
spec.loader.exec_module(readme_tables)

DECIMAL = re.compile(r"\d\.\d")


def test_every_generated_block_page_and_figure_equals_its_source():
    changed = readme_tables.check_or_write(ROOT, write=False)
    assert not changed, f"run python benchmarks/readme_tables.py: {changed}"


def test_every_table_of_numbers_in_the_readme_and_the_docs_is_generated():
    sources = set()
    whole_pages = set(readme_tables.generated_pages(ROOT))  # written from the code, every line
    for page in readme_tables.pages(ROOT):
        if page in whole_pages:
            continue
        lines = page.read_text().splitlines()
        inside = set()
        for block in readme_tables.blocks(lines):
            inside.update(range(block.first, block.last))
        copied = [i + 1 for i, line in enumerate(lines)
                  if line.startswith("|") and DECIMAL.search(line) and i not in inside]
        assert not copied, f"{page.relative_to(ROOT)} lines {copied[:5]} hold numbers in a table no script wrote"
        sources |= {block.path for block in readme_tables.blocks(lines)}
    for expected in ("results/experts/summary.md", "results/full/report.md",
                     "results/full-ray/same_rows.txt", "results/horizon-bound/summary.md"):
        assert expected in sources
    archived = sorted(p for p in sources if p.startswith("results/archive/"))
    assert not archived, f"the README or the docs show numbers older code made: {archived} (rerun them)"


def test_the_readme_fits_a_screenful_of_pages():
    assert len(README.read_text().splitlines()) <= 200, "the README is a front door: the manual is docs/"


def test_a_number_edited_by_hand_is_found(tmp_path):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "t.md").write_text("text\n\n| a | b |\n|---|---|\n| x | 0.50 |\n\n| c |\n|---|\n| 2 |\n")
    readme = "intro\n<!-- generated from r/t.md, table 1 -->\n| a | b |\n|---|---|\n| x | 0.51 |\n" \
             "<!-- end generated -->\nafter\n"
    fixed, changed = readme_tables.regenerate(readme, tmp_path)
    assert changed == ["line 2: r/t.md, table 1"]
    assert "| x | 0.50 |" in fixed and "0.51" not in fixed and fixed.endswith("after\n")
    assert readme_tables.regenerate(fixed, tmp_path)[1] == []
    second = fixed.replace("table 1", "table 2")
    assert "| 2 |" in readme_tables.regenerate(second, tmp_path)[0]


@pytest.mark.parametrize("readme, says", [
    ("<!-- generated from r/missing.md, table 1 -->\n<!-- end generated -->\n", "does not exist"),
    ("<!-- generated from r/t.md, table 3 -->\n<!-- end generated -->\n", "has 1 tables"),
    ("<!-- generated from r/t.md, table 1 -->\n| a |\n", "has no"),
    ("| a |\n<!-- end generated -->\n", "without a start"),
])
def test_a_broken_block_is_one_clear_error(tmp_path, readme, says):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "t.md").write_text("| a |\n|---|\n| 1 |\n")
    with pytest.raises(readme_tables.TableError, match=says):
        readme_tables.regenerate(readme, tmp_path)


def test_a_figure_no_page_shows_is_found_and_removed(tmp_path):
    (tmp_path / "README.md").write_text("front\n")
    (tmp_path / "docs" / "figures" / "old").mkdir(parents=True)
    (tmp_path / "docs" / "page.md").write_text("![a](figures/run/a.png)\n")
    (tmp_path / "results" / "run").mkdir(parents=True)
    (tmp_path / "results" / "run" / "a.png").write_bytes(b"png a")
    (tmp_path / "docs" / "figures" / "old" / "b.png").write_bytes(b"png of a folder being rerun")
    found = [line for line in readme_tables.check_or_write(tmp_path, write=False) if "figure" in line]
    assert found == ["docs/figures/old/b.png: figure no page shows", "docs/figures/run/a.png: figure"]
    readme_tables.check_or_write(tmp_path, write=True)
    assert not (tmp_path / "docs" / "figures" / "old" / "b.png").exists()
    assert (tmp_path / "docs" / "figures" / "run" / "a.png").read_bytes() == b"png a"
