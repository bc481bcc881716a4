"""Data shipped with heightrecon: the seed author's brick example and procedural test surfaces."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def bricks_paths() -> tuple[Path, Path]:
    """Paths of the author's `Bricks.png` texture and the `BricksNormal.png` his tool made from it.

    Boost Software License 1.0 (see `LICENSE` beside them).
    """
    folder = Path(str(files(__name__) / "eberly-bricks"))
    return folder / "Bricks.png", folder / "BricksNormal.png"
