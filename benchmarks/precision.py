"""Precision suite: the default call in float32, the dtype users run, against the truth as the
user sees it.

The accuracy suite runs in float64 and measures errors modulo the null space. This one runs each
rule's default method (and a masked solve) the way users call it — `reconstruct` on 8- and 16-bit
codes and on float normals (as an EXR holds them), float32 — and records, per case:

- ``rmse_user``: RMSE of ``h − truth`` after removing only the mean over the pixels solved for,
  in units of the height range: what a user sees;
- ``rmse_null``: the same modulo the null space of the discretization (unmasked maps only), the
  error the accuracy suite reports; the two differ by the checkerboard modes;
- ``checkerboard``, ``checkerboard_limit``: `Reconstruction.checkerboard` (RMS offset of the
  gradient's null-space components from their region's mean, or from the least-curvature offsets
  where the curvature chooses them) and the most the slopes justify;
- ``warned``: whether `reconstruct` raised a `CheckerboardWarning`;
- ``seconds``: one call after a first call of the same kind.
"""

from __future__ import annotations

import csv
import itertools
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import heightrecon as hr

PLANS = {"quick": (64, ("sinusoid", "author-bricks")), "full": (256, ("sinusoid", "gaussian-bumps", "author-bricks"))}
RULES = [
    *(("one-sided", b) for b in ("wrap", "extrapolate", "free")),
    *(("centred", b) for b in ("wrap", "extrapolate", "duplicate", "free")),
    # The operators other tools use, each once, with a rule that wraps and two that do not.
    ("sobel", "free"),
    ("scharr", "extrapolate"),
    ("prewitt", "wrap"),
]
COLUMNS = (
    "surface",
    "size",
    "disc",
    "bits",
    "method",
    "masked",
    "rmse_user",
    "rmse_null",
    "checkerboard",
    "checkerboard_limit",
    "warned",
    "converged",
    "iterations",
    "seconds",
)


def surface(name: str, size: int) -> np.ndarray:
    shape = (size, size - size // 8)  # non-square; odd where size // 8 is odd
    if name == "author-bricks":
        height = np.asarray(hr.surfaces.bricks((size, size)), np.float64)[: shape[0], : shape[1]]
    else:
        height = np.asarray(getattr(hr.surfaces, name.replace("-", "_"))(shape), np.float64)
    return (height - height.min()) / (height.max() - height.min())


def disk(shape) -> np.ndarray:
    rows, cols = np.indices(shape)
    return (rows - shape[0] / 2) ** 2 + (cols - shape[1] / 2) ** 2 < (0.45 * min(shape)) ** 2


#: How the maps are stored: 8- and 16-bit codes, and float32 normals (no quantization step, so no
#: regularizer: the centred checkerboards are the least curved ones the slopes allow).
STORAGES = (8, 16, "float")


def measure(truth, disc, bits, masked) -> dict:
    normals = hr.normals_from_height(truth, disc)
    codes = np.asarray(normals, np.float32) if bits == "float" else hr.encode(normals, bits=bits)
    mask = disk(truth.shape) if masked else None
    call = lambda: hr.reconstruct(codes, disc, mask=mask)  # noqa: E731
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = call()
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        call().height.block_until_ready()
    seconds = time.perf_counter() - start
    height = np.asarray(result.height, np.float64)
    inside = np.ones(truth.shape, bool) if mask is None else mask
    error = (height - truth)[inside]
    null = float(hr.rmse_modulo_null_space(height, truth, disc)) if mask is None else float("nan")
    return {
        "method": result.method,
        "rmse_user": float(np.sqrt(np.mean((error - error.mean()) ** 2))),
        "rmse_null": null,
        "checkerboard": float(getattr(result, "checkerboard", np.nan)),
        "checkerboard_limit": float(getattr(result, "checkerboard_limit", np.nan)),
        "warned": any(issubclass(w.category, getattr(hr, "CheckerboardWarning", ())) for w in caught),
        "converged": bool(result.converged),
        "iterations": int(result.iterations),
        "seconds": seconds,
    }


def storage_name(bits) -> str:
    return "float32" if bits == "float" else f"{bits}-bit"


def main(mode: str, out: Path) -> None:
    size, surfaces = PLANS[mode]
    rows = []
    for name, (scheme, boundary), bits, masked in itertools.product(surfaces, RULES, STORAGES, (False, True)):
        truth = surface(name, size)
        disc = hr.Discretization(scheme, boundary, scale=4.0, left_handed=True, y_axis="up")
        row = {
            "surface": name,
            "size": f"{truth.shape[0]}x{truth.shape[1]}",
            "disc": f"{scheme} {boundary}",
            "bits": bits,
            "masked": masked,
            **measure(truth, disc, bits, masked),
        }
        rows.append(row)
        print(
            f"  {name:14s} {row['disc']:21s} {storage_name(bits):7s} {'masked' if masked else '      '} "
            f"{row['method']:4s} user {row['rmse_user']:.2e}  null {row['rmse_null']:.2e}  "
            f"checkerboard {row['checkerboard']:.1e}",
            flush=True,
        )
    with open(out / "precision.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2]))
