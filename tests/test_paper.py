"""The paper's tables are the committed benchmark output, not typed by hand."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "full" / "tables"


def _run_module():
    spec = importlib.util.spec_from_file_location("benchmarks_run", ROOT / "benchmarks" / "run.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.skipif(not RESULTS.is_dir(), reason="no committed full benchmark results")
def test_paper_tables_match_committed_results():
    blocks = _run_module().paper_blocks((ROOT / "paper" / "paper.md").read_text())
    assert blocks, "paper.md has no generated tables"
    for name, body in blocks.items():
        assert body == (RESULTS / f"{name}.md").read_text(), f"table {name} differs from the results"


def test_paper_figures_exist():
    text = (ROOT / "paper" / "paper.md").read_text()
    for name in _run_module().PAPER_FIGURE_NAMES:
        assert f"figures/{name}" in text
