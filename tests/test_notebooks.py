"""The notebooks: each is paired with its jupytext script, runs from a clean kernel at its default
size, draws its figures and prints the numbers committed with it.

``python notebooks/execute.py`` re-executes and rewrites them; the re-execution here uses the same
functions (``notebooks/execute.py``), so the two cannot disagree on the kernel, size or backend.

A printed number matches its committed value when

* it is written as an integer (no decimal point, no exponent: counts, shapes, percentages): exactly;
* it is written as a float: within ``RTOL`` relative plus ``ATOL`` absolute, or within one unit of
  its last printed digit (the printed rounding of a value that moved by far less than ``RTOL``
  can still flip that digit);

and the text around the numbers must be identical. Standard output, results and the text of
figures (``<Figure size 720x360 with 2 Axes>``) are compared; standard error (log lines of JAX and
the kernel, which depend on the machine) is not.
"""

from __future__ import annotations

import difflib
import importlib.util
import math
import os
import re
from decimal import Decimal
from pathlib import Path

import pytest
from conftest import FAST_COMPILE_FLAGS

nbformat = pytest.importorskip("nbformat")
pytest.importorskip("nbclient")
pytest.importorskip("jupytext")
pytest.importorskip("matplotlib")
pytest.importorskip("ipykernel")

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"

#: The notebooks there are. A notebook is added with the issue that brings its subject, never before.
EXPECTED = [
    "01_seed_example",
    "02_centred_null_space",
    "03_differentiable",
    "04_identify_maker",
    "05_perspective_depth",
]

#: Relative and absolute tolerance for a printed float.
RTOL = 1e-6
ATOL = 1e-9

# A number standing on its own: not part of a name (uint8, float64, x64) or of a longer number.
NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+(?:\.\d+)?(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?|nan|inf)(?![\w])")


def _execute_module():
    spec = importlib.util.spec_from_file_location("notebooks_execute", NOTEBOOK_DIR / "execute.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _paths() -> list[Path]:
    return [NOTEBOOK_DIR / f"{name}.ipynb" for name in EXPECTED]


def _text(cell) -> str:
    """The compared text of a code cell's outputs: standard output, results, figures' text."""
    parts = []
    for output in cell.get("outputs", []):
        kind = output.get("output_type")
        if kind == "stream" and output.get("name") == "stdout":
            parts.append(output["text"])
        elif kind in ("execute_result", "display_data"):
            parts.append(output.get("data", {}).get("text/plain", "") + "\n")
        elif kind == "error":
            parts.append(f"{output['ename']}: {output['evalue']}\n")
    return "".join(parts)


def _images(nb) -> int:
    return sum(
        "image/png" in output.get("data", {})
        for cell in nb.cells
        if cell.cell_type == "code"
        for output in cell.get("outputs", [])
    )


def _errors(nb) -> list[str]:
    return [
        f"cell {k}: {output['ename']}: {output['evalue']}"
        for k, cell in enumerate(nb.cells)
        if cell.cell_type == "code"
        for output in cell.get("outputs", [])
        if output.get("output_type") == "error"
    ]


def _is_integer(token: str) -> bool:
    return re.fullmatch(r"[-+]?\d+", token) is not None


def _last_digit(token: str) -> float:
    """One unit of the last digit `token` prints: 0.01 for "2.59", 1e-4 for "2.89e-02"."""
    exponent = Decimal(token).as_tuple().exponent
    return 0.0 if not isinstance(exponent, int) else 10.0**exponent


def _number_matches(committed: str, fresh: str) -> bool:
    if _is_integer(committed) or _is_integer(fresh):
        return committed == fresh
    old, new = float(committed), float(fresh)
    if math.isnan(old) or math.isnan(new) or math.isinf(old) or math.isinf(new):
        return committed == fresh
    allowed = max(RTOL * abs(old) + ATOL, _last_digit(committed) * (1 + 1e-9), _last_digit(fresh) * (1 + 1e-9))
    return abs(new - old) <= allowed


def output_drift(name: str, index: int, committed: str, fresh: str) -> list[str]:
    """What differs between a cell's committed and fresh output text, one line per difference."""
    if NUMBER.sub("#", committed) != NUMBER.sub("#", fresh):
        diff = "\n".join(
            difflib.unified_diff(committed.splitlines(), fresh.splitlines(), "committed", "now", lineterm="")
        )
        return [f"{name}, cell {index}: the text of the output changed:\n{diff}"]
    problems = []
    for k, (old, new) in enumerate(zip(NUMBER.findall(committed), NUMBER.findall(fresh), strict=True)):
        if not _number_matches(old, new):
            rule = "exact (an integer)" if _is_integer(old) else f"rtol {RTOL:g} + atol {ATOL:g} or one last digit"
            line = next(line for line in committed.splitlines() if old in line)
            problems.append(
                f"{name}, cell {index}: number {k + 1} of the output drifted: committed {old}, now {new} "
                f"(tolerance: {rule}); committed line: {line.strip()!r}"
            )
    return problems


def test_notebooks_are_there():
    """One script and one executed notebook per subject, and nothing else (no placeholders)."""
    assert sorted(p.stem for p in NOTEBOOK_DIR.glob("*.ipynb")) == EXPECTED
    assert sorted(p.stem for p in NOTEBOOK_DIR.glob("[0-9][0-9]_*.py")) == EXPECTED
    assert not (NOTEBOOK_DIR / "build.py").exists()


@pytest.mark.parametrize("path", _paths(), ids=lambda p: p.stem)
def test_notebook_is_paired_and_committed_executed(path):
    """The script and the notebook hold the same cells; the notebook carries its outputs."""
    execute = _execute_module()
    committed, script = execute.read_pair(path)
    assert committed.metadata.get("jupytext", {}).get("formats") == "ipynb,py:percent", (
        f"{path.name} is not paired with {path.stem}.py: run python notebooks/execute.py"
    )
    cells = [(c.cell_type, c.source) for c in committed.cells]
    assert cells == [(c.cell_type, c.source) for c in script.cells], (
        f"{path.name} and {path.stem}.py differ: run python notebooks/execute.py (jupytext --sync, then execution)"
    )
    code = [c for c in committed.cells if c.cell_type == "code"]
    assert all(c.execution_count == k + 1 for k, c in enumerate(code)), f"{path.name} is not committed executed"
    assert _images(committed), f"{path.name} is committed without its figures"
    assert not _errors(committed), f"{path.name} is committed with errors: {_errors(committed)}"
    assert not any("execution" in c.metadata for c in committed.cells), f"{path.name} has execution timestamps"
    volatile = re.compile(r"0x[0-9a-f]{6,}|\d{4}-\d\d-\d\dT\d\d:\d\d")  # memory addresses, timestamps
    texts = [_text(c) for c in code]
    assert not [t for t in texts if volatile.search(t)], f"{path.name} prints addresses or timestamps"


# Kernel start-up and messaging emit deprecation notices from the Jupyter stack, not from the
# notebooks' code; errors inside the notebooks still fail the test through CellExecutionError.
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.filterwarnings("ignore::ResourceWarning")
@pytest.mark.filterwarnings("ignore::RuntimeWarning:zmq.*")
@pytest.mark.parametrize("path", _paths(), ids=lambda p: p.stem)
def test_notebook_reproduces_its_outputs(path, monkeypatch):
    """Re-executed from a clean kernel at its default size, the notebook draws and prints what it
    was committed with.

    The kernel compiles with the suite's fast flags (`conftest.FAST_COMPILE_FLAGS`): the notebooks
    compute in float64, where those flags move a result by a few ulp, far inside the tolerances
    above; ``HEIGHTRECON_TEST_FAST_COMPILE=off`` runs them as ``notebooks/execute.py`` does."""
    if os.environ.get("HEIGHTRECON_TEST_FAST_COMPILE") != "off":
        monkeypatch.setenv("XLA_FLAGS", f"{os.environ.get('XLA_FLAGS', '')} {FAST_COMPILE_FLAGS}".strip())
    execute = _execute_module()
    committed = nbformat.read(path, as_version=4)
    fresh = execute.execute(committed)
    assert not _errors(fresh), f"{path.name}: {_errors(fresh)}"
    assert _images(fresh), f"{path.name} drew no figure"
    assert len(fresh.cells) == len(committed.cells)
    problems = [
        problem
        for k, (old, new) in enumerate(zip(committed.cells, fresh.cells, strict=True))
        if old.cell_type == "code"
        for problem in output_drift(path.name, k, _text(old), _text(new))
    ]
    assert not problems, "\n".join(problems) + "\n(python notebooks/execute.py re-commits the outputs)"


@pytest.mark.parametrize(
    "committed, fresh, drifted",
    [
        ("RMSE 2.592 grey levels\n", "RMSE 2.592 grey levels\n", False),
        ("RMSE 2.592 grey levels\n", "RMSE 2.593 grey levels\n", False),  # one last digit: a rounding flip
        ("RMSE 2.592 grey levels\n", "RMSE 2.594 grey levels\n", True),
        ("residual 6.1e-16\n", "residual 4.4e-16\n", False),  # rounding noise, below ATOL
        ("weight 8.201973599897474e-05\n", "weight 8.201974e-05\n", False),
        ("weight 8.201973599897474e-05\n", "weight 8.2025e-05\n", True),
        ("pixels that differ: 0\n", "pixels that differ: 1\n", True),
        ("(512, 512, 4) uint8\n", "(512, 512, 4) uint16\n", True),
        ("share 53%\n", "share 54%\n", True),
        ("loss 3.75e-03 -> 6.81e-09\n", "loss 3.75e-03 -> 6.81e-09 (0.2 s)\n", True),
    ],
)
def test_output_comparison(committed, fresh, drifted):
    """The comparison itself: tolerant to the last printed digit of a float, exact otherwise."""
    problems = output_drift("x.ipynb", 1, committed, fresh)
    assert bool(problems) == drifted, problems
