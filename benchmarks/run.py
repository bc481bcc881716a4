"""Run the benchmarks and regenerate every table and figure from what they measured.

    python benchmarks/run.py --quick            # a few minutes: small sizes, results/quick/
    python benchmarks/run.py --full             # paper size: results/full/, then paper/report.md's tables
    python benchmarks/run.py --report results/full   # tables and figures again from the CSV/JSON

See benchmarks/README.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PAPER = ROOT / "paper" / "paper.md"  # the JOSS paper: prose that names the headline figures
REPORT = ROOT / "paper" / "report.md"  # the technical report: every generated table
#: The documents whose ``<!-- table:NAME -->`` blocks a full run rewrites.
PAPER_DOCUMENTS = (PAPER, REPORT)
PAPER_FIGURES = ROOT / "paper" / "figures"
sys.path.insert(0, str(HERE))

import report  # noqa: E402

#: Figures the paper and the report include, copied next to them by a full run.
PAPER_FIGURE_NAMES = ("error_maps_detail.png", "error_vs_bits.png", "error_vs_noise.png", "time_vs_size.png")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                return round(int(line.split()[1]) / 2**20, 1)
    except OSError:
        pass
    return None


def machine() -> dict:
    import jax
    import numpy

    import heightrecon
    from heightrecon._reconstruct import METHODS

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = ""
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "memory_gib": _memory_gib(),
        "load_average_at_start": os.getloadavg(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "numpy": numpy.__version__,
        "heightrecon": heightrecon.__version__,
        "git_commit": commit,
        "methods": list(METHODS),
    }


SUITES = ("accuracy", "precision", "speed")


def _suite(name: str, mode: str, out: Path) -> tuple[float, float]:
    """Run one suite in its own process: (wall seconds, CPU seconds of it and its children)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, str(HERE / f"{name}.py"), mode, str(out)], check=True, cwd=HERE)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return time.perf_counter() - start, cpu


def regenerate(out: Path) -> dict[str, str]:
    """Tables and figures of one results folder from its accuracy.csv and speed.json."""
    tables = {}
    if (out / "accuracy.csv").exists():
        rows = report.read_csv(out / "accuracy.csv")
        tables.update(report.accuracy_tables(rows))
        report.accuracy_figures(rows, out / "figures")
    if (out / "precision.csv").exists():
        tables["precision"] = report.precision_table(report.read_csv(out / "precision.csv"))
    if (out / "speed.json").exists():
        speed = json.loads((out / "speed.json").read_text())
        tables.update(report.speed_tables(speed))
        report.speed_figure(speed, out / "figures" / "time_vs_size.png")
    report.write_tables(tables, out)
    return tables


_BLOCK = re.compile(r"(<!-- table:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /table -->)", re.S)


#: Blocks ``<!-- identify-table:NAME -->`` hold ``results/identify/quick/tables/NAME.md``, written
#: by `identify.py` (a suite of its own).
IDENTIFY_TABLES = HERE / "results" / "identify" / "quick" / "tables"
_IDENTIFY_BLOCK = re.compile(r"(<!-- identify-table:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /table -->)", re.S)


def identify_blocks(text: str) -> dict[str, str]:
    """The identification suite's tables inside one of the PAPER_DOCUMENTS, by name."""
    return {m["name"]: m["body"] for m in _IDENTIFY_BLOCK.finditer(text)}


def _fill(block: re.Pattern, tables: Path) -> None:
    """Replace each `block` of the documents by ``tables/NAME.md``; a table that does not exist
    (a suite that has not run) leaves its block as it was."""

    def fill(match):
        table = tables / f"{match['name']}.md"
        return match.group(1) + table.read_text() + match.group(4) if table.exists() else match.group(0)

    for document in PAPER_DOCUMENTS:
        if document.exists():
            text = document.read_text()
            filled = block.sub(fill, text)
            if filled != text:
                document.write_text(filled)


def update_identify_tables(tables: Path = IDENTIFY_TABLES) -> None:
    """Replace each ``<!-- identify-table:NAME -->`` block of the documents by ``tables/NAME.md``."""
    _fill(_IDENTIFY_BLOCK, tables)


#: Blocks ``<!-- SUITE-table:MODE -->`` hold ``results/SUITE/MODE/SUITE.md``, written by the
#: suite's script: ``consistent.py`` (``quick``, ``quick-float64``, ``full``, ``full-float64``) and
#: ``jumps.py`` (``quick``, ``full``). They are suites of their own, not run by this script.
RESULTS = HERE / "results"


def _suite_block(suite: str) -> re.Pattern:
    return re.compile(rf"(<!-- {suite}-table:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /table -->)", re.S)


def suite_blocks(text: str, suite: str) -> dict[str, str]:
    """A suite's tables inside one of the PAPER_DOCUMENTS, by mode."""
    return {m["name"]: m["body"] for m in _suite_block(suite).finditer(text)}


def update_suite_tables(suite: str, results: Path = RESULTS) -> None:
    """Replace each ``<!-- SUITE-table:MODE -->`` block of the documents by its table."""
    for document in PAPER_DOCUMENTS:
        if document.exists():
            text = document.read_text()

            def fill(match):
                table = results / suite / match["name"] / f"{suite}.md"
                return match.group(1) + table.read_text() + match.group(4) if table.exists() else match.group(0)

            filled = _suite_block(suite).sub(fill, text)
            if filled != text:
                document.write_text(filled)


def paper_blocks(text: str) -> dict[str, str]:
    """The generated tables inside one of the PAPER_DOCUMENTS (paper.md, report.md), by name."""
    return {m["name"]: m["body"] for m in _BLOCK.finditer(text)}


def update_paper(out: Path) -> None:
    """Replace each ``<!-- table:NAME -->`` block of report.md (and of paper.md, should it hold
    one) by ``out/tables/NAME.md``, and copy the figures the two include."""
    _fill(_BLOCK, out / "tables")
    PAPER_FIGURES.mkdir(parents=True, exist_ok=True)
    for name in PAPER_FIGURE_NAMES:
        if (out / "figures" / name).exists():
            shutil.copy2(out / "figures" / name, PAPER_FIGURES / name)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--quick", action="store_true", help="small sizes, a few minutes")
    group.add_argument("--full", action="store_true", help="paper sizes; updates the report's tables")
    group.add_argument(
        "--report", type=Path, metavar="FOLDER", help="regenerate tables and figures of FOLDER from its CSV and JSON"
    )
    parser.add_argument("--out", type=Path, help="results folder (default results/quick or results/full)")
    parser.add_argument("--only", choices=SUITES, help="run one suite")
    args = parser.parse_args(argv)

    if args.report:
        regenerate(args.report.resolve())
        if args.report.resolve() == (HERE / "results" / "full").resolve():
            update_paper(args.report.resolve())
        return
    mode = "quick" if args.quick else "full"
    out = (args.out or HERE / "results" / mode).resolve()
    out.mkdir(parents=True, exist_ok=True)
    meta = {"mode": mode, **machine(), "seconds": {}, "cpu_seconds": {}}
    for suite in SUITES:
        if args.only in (None, suite):
            print(f"== {suite} ({mode})", flush=True)
            wall, cpu = _suite(suite, mode, out)
            meta["seconds"][suite], meta["cpu_seconds"][suite] = round(wall, 1), round(cpu, 1)
    meta["load_average_at_end"] = os.getloadavg()
    previous = out / "meta.json"
    if args.only and previous.exists():  # keep the other suite's record
        old = json.loads(previous.read_text())
        for key in ("seconds", "cpu_seconds"):
            meta[key] = {**old.get(key, {}), **meta[key]}
    previous.write_text(json.dumps(meta, indent=1) + "\n")
    regenerate(out)
    if mode == "full" and out == (HERE / "results" / "full").resolve():
        update_paper(out)
    print(f"wrote {out}; total {sum(meta['seconds'].values()):.0f} s", flush=True)


if __name__ == "__main__":
    main()
