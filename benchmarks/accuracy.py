"""Accuracy suite: every surface, discretization, storage rule, noise level and method.

Each case makes a normal map (`cases.make_map`), hands the decoded normals to every registered
method of `heightrecon` and to the two literature baselines, and measures what came back:

- ``rmse``, ``max_error``: of ``h - truth`` modulo the null space of the map's discretization
  (the free constants no map can fix), in units of the height range.
- ``exact_fraction``: pixels whose normal, re-encoded from the reconstruction with the map's own
  bits and rounding, equals the input byte for byte (quantized maps only).
- ``angular_error_deg``: mean angle between the reconstruction's normals and the input normals.
- ``consistency_residual``: the largest consistency condition of the input (Eq 13, 16, 18, 20, 22,
  24), from the telescoping inverse; a property of the map, repeated on each of its rows.
- ``slope_residual``: root-mean-square of ``D h - g``, the reconstruction's slopes against the input.
- ``seconds``: one call of `reconstruct` (or of a baseline), after a first call on the same
  shape (first-call compile times are in the speed suite).

Methods are data: whatever `heightrecon._reconstruct.METHODS` holds when the suite runs; a method
that refuses a case (its `ValueError`) is recorded as ``n/a``.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from cases import (  # noqa: E402
    DISCRETIZATIONS,
    ENCODINGS,
    SEED_DISC,
    SURFACES,
    Case,
    Map,
    Unavailable,
    make_map,
)
from report import error_map_figure  # noqa: E402

import heightrecon as hr  # noqa: E402
from heightrecon._reconstruct import METHODS  # noqa: E402
from heightrecon.baselines import frankot_chellappa, pixel_gradients, simchony  # noqa: E402
from heightrecon.data import bricks_paths  # noqa: E402
from heightrecon.io import read_image  # noqa: E402

NOT_CONVERGED = getattr(hr, "NotConvergedError", ())
BASELINES = {"frankot-chellappa": frankot_chellappa, "simchony": simchony}

COLUMNS = (
    "study",
    "surface",
    "kind",
    "height",
    "width",
    "disc",
    "bits",
    "rounding",
    "noise",
    "method",
    "status",
    "rmse",
    "max_error",
    "exact_fraction",
    "angular_error_deg",
    "consistency_residual",
    "slope_residual",
    "converged",
    "iterations",
    "seconds",
    "note",
)


@dataclasses.dataclass(frozen=True)
class Plan:
    """Which cases a mode runs."""

    paper_size: int
    grid_size: int
    grid_surfaces: tuple[str, ...]
    encodings: tuple[tuple[int, str], ...]
    noises: tuple[float, ...]


PLANS = {
    "quick": Plan(64, 64, ("author-bricks",), ENCODINGS[:2], (0.0, 0.01)),
    "full": Plan(512, 128, ("gaussian-bumps", "author-bricks"), ENCODINGS, (0.0, 0.01, 0.03)),
}


def method_names() -> list[str]:
    return list(METHODS) + list(BASELINES)


def cases(plan: Plan):
    """The seed's own file, every surface at the paper size, then the full sweep on a few."""
    yield Case("seed", "author-bricks", 512, SEED_DISC, 8, "truncate", 0.0)
    for surface in SURFACES:
        for bits, rounding in ((0, "none"), (8, "truncate")):
            yield Case("surfaces", surface, plan.paper_size, SEED_DISC, bits, rounding, 0.0)
    for surface in plan.grid_surfaces:
        for disc in DISCRETIZATIONS:
            for bits, rounding in plan.encodings:
                for noise in plan.noises:
                    yield Case("grid", surface, plan.grid_size, disc, bits, rounding, noise)


class Solvers:
    """Every method's solve, each run once on a shape before it is timed.

    Registered methods are called through `heightrecon.reconstruct`, as users call them. The
    baselines are jitted on the per-pixel gradients, one compile per shape.
    """

    def __init__(self):
        self._baselines = {name: jax.jit(function) for name, function in BASELINES.items()}
        self._warm = set()

    def _solve(self, method: str, disc_name: str, bits: int, rounding: str, normals):
        disc = DISCRETIZATIONS[disc_name]
        if method in BASELINES:
            return {"height": self._baselines[method](*pixel_gradients(normals, disc))}
        stored = {"bits": bits, "rounding": rounding} if bits else {}
        r = hr.reconstruct(normals, disc, method=method, **stored)
        out = {"height": r.height, "converged": r.converged, "iterations": r.iterations}
        if r.row_residuals is not None:
            out["consistency"] = r.max_consistency_residual
        return out

    def __call__(self, method: str, disc_name: str, bits: int, rounding: str, normals):
        key = (method, disc_name, bits, rounding, normals.shape)
        if key not in self._warm:
            jax.block_until_ready(self._solve(method, disc_name, bits, rounding, normals))
            self._warm.add(key)
        start = time.perf_counter()
        out = jax.block_until_ready(self._solve(method, disc_name, bits, rounding, normals))
        return out, time.perf_counter() - start


def measure(case: Case, made: Map, height: jax.Array) -> dict:
    """The metrics of one reconstruction (see the module docstring)."""
    disc = DISCRETIZATIONS[case.disc]
    truth = jnp.asarray(made.truth)
    error = np.asarray(hr.error_modulo_null_space(height, truth, disc))
    normals_in = jnp.asarray(made.normals)
    normals_out = hr.normals_from_height(height, disc)
    cosine = jnp.clip(jnp.sum(normals_in * normals_out, axis=-1), -1.0, 1.0)
    p_in, q_in = hr.slopes_from_normals(normals_in, disc)
    p_out, q_out = hr.height_gradient(height, disc)
    slope = jnp.sqrt(jnp.mean((p_out - p_in) ** 2 + (q_out - q_in) ** 2) / 2)
    exact = math.nan
    if made.codes is not None:
        codes = np.asarray(hr.encode(normals_out, bits=case.bits, rounding=case.rounding))
        exact = float(np.mean(np.all(codes == made.codes, axis=-1)))
    return {
        "rmse": float(np.sqrt(np.mean(error**2))),
        "max_error": float(np.abs(error).max()),
        "exact_fraction": exact,
        "angular_error_deg": float(jnp.degrees(jnp.mean(jnp.arccos(cosine)))),
        "slope_residual": float(slope),
    }


def _load_truth(case: Case, cache: dict) -> np.ndarray:
    key = (case.surface, case.size)
    if key not in cache:
        cache[key] = SURFACES[case.surface][1](case.size)
    return cache[key]


def _seed_map(case: Case, truth: np.ndarray) -> Map:
    """The author's own `BricksNormal.png`, read from the file (not re-made)."""
    _, normal_path = bricks_paths()
    codes = read_image(normal_path)[..., :3]
    made = make_map(case, truth)
    if not np.array_equal(codes, made.codes):
        raise RuntimeError("BricksNormal.png differs from the map the forward model makes.")
    return Map(truth, np.asarray(hr.decode(codes, bits=8, rounding="truncate")), codes)


def run(plan: Plan, echo=print) -> tuple[list[dict], dict[str, np.ndarray]]:
    """All cases of `plan`: the rows of the CSV, and the error maps of the seed's own file."""
    solvers = Solvers()
    seed_errors = {}
    truths: dict = {}
    rows = []
    skipped = set()
    for case in cases(plan):
        try:
            truth = _load_truth(case, truths)
        except Unavailable as why:
            if case.surface not in skipped:
                echo(f"  skipping {case.surface}: {why}")
                skipped.add(case.surface)
            continue
        made = _seed_map(case, truth) if case.study == "seed" else make_map(case, truth)
        normals = jnp.asarray(made.normals)
        base = {
            **dataclasses.asdict(case),
            "kind": SURFACES[case.surface][0],
            "height": truth.shape[0],
            "width": truth.shape[1],
        }
        consistency = math.nan
        results = []
        for method in method_names():
            row = dict(base, method=method, status="ok", note="")
            try:
                out, seconds = solvers(method, case.disc, case.bits, case.rounding, normals)
            except NOT_CONVERGED as why:
                row.update(status="not converged", note=str(why)[:200])
                results.append(row)
                continue
            except ValueError as why:
                row.update(status="n/a", note=str(why).split(". ")[0])
                results.append(row)
                continue
            except Exception as why:  # a failure is a result too: record it, keep going
                row.update(status="failed", note=f"{type(why).__name__}: {why}"[:200])
                results.append(row)
                continue
            row.update(measure(case, made, out["height"]), seconds=seconds)
            if case.study == "seed":
                seed_errors[method] = np.asarray(
                    hr.error_modulo_null_space(out["height"], jnp.asarray(truth), DISCRETIZATIONS[case.disc])
                )
            if "converged" in out:
                row.update(converged=bool(np.all(out["converged"])), iterations=int(np.max(out["iterations"])))
            if "consistency" in out:
                consistency = float(out["consistency"])
            results.append(row)
        for row in results:
            row["consistency_residual"] = consistency
        rows.extend(results)
        summary = "  ".join(
            f"{r['method']}={r['rmse']:.2e}" if r["status"] == "ok" else f"{r['method']}={r['status']}" for r in results
        )
        echo(
            f"  {case.study:<8} {case.surface:<15} {case.disc:<21} {case.bits:>2} "
            f"{case.rounding:<8} noise={case.noise:<5g} {summary}"
        )
    return rows, seed_errors


def write_csv(rows: list[dict], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _format(row.get(k, "")) for k in COLUMNS})


def _format(value):
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    return value


def main(argv=None):
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=sorted(PLANS))
    parser.add_argument("out", type=Path)
    args = parser.parse_args(argv)
    rows, seed_errors = run(PLANS[args.mode], echo=lambda s: print(s, file=sys.stderr, flush=True))
    write_csv(rows, args.out / "accuracy.csv")
    title = "Error modulo the null space on the author's BricksNormal.png (8-bit, seed discretization): whole map"
    error_map_figure(seed_errors, args.out / "figures" / "error_maps.png", title)
    crops = {name: e[:64, :64] for name, e in seed_errors.items()}
    error_map_figure(
        crops, args.out / "figures" / "error_maps_detail.png", title.replace("whole map", "top-left 64 × 64 pixels")
    )


if __name__ == "__main__":
    main()
