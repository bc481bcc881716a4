"""Markdown tables of the benchmarks' results."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path


def markdown(headers: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A Markdown table: the header line, the rule under it and one line per row, each cell as
    `str` writes it; no newline after the last line."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def write_results(directory: Path, name: str, records: list, caption: str, headers: Sequence[str], rows) -> str:
    """Write `records` to ``name.json`` and the table of `rows` under its `caption` to ``name.md``
    in `directory` (made if missing); return the table."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / f"{name}.json").write_text(json.dumps(records, indent=1) + "\n")
    table = markdown(headers, rows)
    (directory / f"{name}.md").write_text(caption + "\n\n" + table + "\n")
    return table
