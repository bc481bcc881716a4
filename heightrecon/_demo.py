"""The main job on built-in data: make an 8-bit normal map the seed's way and invert it.

The map records its convention, discretization and rounding (as `heightrecon normals` does), so
``heightrecon height heightrecon-demo/normal_map.png -o h.png`` reads it with the settings that
made it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ._discretization import seed_example
from ._encoding import encode
from ._forward import normals_from_height
from ._metrics import error_modulo_null_space
from ._reconstruct import reconstruct
from .conventions import Convention
from .io import write_image, write_normal_map
from .surfaces import bricks


def _to_uint16(h: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Heights → 16-bit codes with the offset and scale that map codes back: h = offset + scale·c."""
    lo, hi = float(h.min()), float(h.max())
    scale = (hi - lo) / 65535 if hi > lo else 1.0
    return np.round((h - lo) / scale).astype(np.uint16), lo, scale


def run_demo(
    out: Path, *, size: int = 256, methods=("telescoping", "fft"), overwrite: bool = False, echo=print
) -> dict:
    """Procedural bricks → 8-bit normal map (seed's example settings) → heights; writes PNGs.

    The normal map records the seed's convention, discretization and truncation. Each method is
    timed on its second call, after compiling on the first.
    """
    out = Path(out)
    disc = seed_example()
    truth = bricks((size, size))
    echo(f"heightrecon demo: procedural bricks {size}x{size}, {_describe(disc)}, 8-bit truncation")
    normals = np.asarray(normals_from_height(truth, disc))
    codes = np.asarray(encode(normals, bits=8, rounding="truncate"))
    paths = {"normal_map": out / "normal_map.png"}
    planned = [paths["normal_map"]] + [out / f"height_{m}.png" for m in methods]
    existing = [str(p) for p in planned if p.exists()]
    if existing and not overwrite:
        raise ValueError(f"{existing[0]}: file exists; pass --overwrite to replace the demo's outputs.")
    write_normal_map(
        paths["normal_map"],
        normals,
        bits=8,
        rounding="truncate",
        convention=Convention.from_discretization(disc),
        disc=disc,
        overwrite=overwrite,
    )
    results = {}
    for method in methods:
        reconstruct(codes, disc, method=method, rounding="truncate").height.block_until_ready()
        start = time.perf_counter()
        result = reconstruct(codes, disc, method=method, rounding="truncate")
        result.height.block_until_ready()
        elapsed = time.perf_counter() - start
        seen = np.asarray(result.height, np.float64) - np.asarray(truth, np.float64)
        rmse_seen = float(np.sqrt(np.mean((seen - seen.mean()) ** 2)))
        error = np.asarray(error_modulo_null_space(result.height, truth, disc))
        rmse = float(np.sqrt(np.mean(error**2)))
        worst = float(np.abs(error).max())
        height16, offset, scale = _to_uint16(np.asarray(result.height))
        path = out / f"height_{method}.png"
        write_image(
            path,
            height16,
            overwrite=overwrite,
            attributes={"heightrecon:offset": str(offset), "heightrecon:scale": str(scale)},
        )
        paths[f"height_{method}"] = path
        line = (
            f"  {method:<12} RMSE {rmse_seen:.3e} as seen, {rmse:.3e} modulo the free constants  "
            f"max error {worst:.3e}  ({elapsed:.2f} s)"
        )
        misfit = result.max_consistency_residual
        if misfit is not None:
            line += f"  max consistency residual {float(misfit):.3e}"
        echo(line)
        results[method] = {"rmse": rmse, "rmse_seen": rmse_seen, "max_error": worst, "seconds": elapsed}
    echo(
        "  (errors in height units, range 0..1: as seen, after removing only the mean; and after "
        "removing the free constants, which telescoping takes from the seed's rule)"
    )
    for path in paths.values():
        echo(f"  wrote {path}")
    return {"paths": paths, "results": results}


def _describe(disc) -> str:
    return (
        f"{disc.scheme} differences, {disc.boundary} boundary, scale {disc.scale[0]:g}, "
        f"{'left' if disc.left_handed else 'right'}-handed, y {disc.y_axis}"
    )
