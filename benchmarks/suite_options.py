"""What the suites that run on their own (`consistent.py`, `jumps.py`, `survey.py`,
`identify.py`) share on their command line: ``--quick`` (the default) or ``--full``, and
``--out``, whose default is ``results/SUITE/MODE``."""

from __future__ import annotations

import argparse
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def parser(doc: str, suite: str, *, quick: str, full: str) -> argparse.ArgumentParser:
    """The suite's parser with ``--quick``, ``--full`` and ``--out``; `doc`'s first line describes it."""
    made = argparse.ArgumentParser(description=doc.splitlines()[0])
    mode = made.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help=f"{quick} (default)")
    mode.add_argument("--full", action="store_true", help=full)
    made.add_argument("--out", type=Path, help=f"results folder (default results/{suite}/<mode>)")
    return made


def mode(args: argparse.Namespace) -> str:
    return "full" if args.full else "quick"


def folder(args: argparse.Namespace, suite: str, name: str | None = None) -> Path:
    """``--out``, else ``results/SUITE/NAME`` (the mode by default), created if missing."""
    out = (args.out or RESULTS / suite / (name or mode(args))).resolve()
    out.mkdir(parents=True, exist_ok=True)
    return out
