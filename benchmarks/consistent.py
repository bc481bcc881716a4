"""Quantization-consistent reconstruction against least squares and telescoping.

    python benchmarks/consistent.py --quick   # 96², two rules: results/consistent/quick/
    python benchmarks/consistent.py --full    # 512², four rules (the issue's setting): results/consistent/full/

Each map is a benchmark surface (`cases.SURFACES`: smooth analytic, kinked analytic, texture),
made by the seed's rule (σ = 4, left-handed, y up) with one-sided or centred differences, under
wrap-around and the non-periodic extrapolating rule (Eq 7/10), stored at 8 bits (truncate, round)
or 16 bits (truncate). Every call is ``reconstruct`` on the codes as a user makes it, eager, in
float32 with the 8-bit storages, or with `--float64` in float64 with the 16-bit one (which
`Consistent` needs float64 for; results in ``<mode>-float64/``):

- ``least squares``: ``method="auto"`` (FFT under wrap-around, CG otherwise);
- ``telescoping``: the exact inverse of Section 3;
- ``consistent``: `heightrecon.Consistent` with its defaults.

Errors are RMSE modulo the null space (`rmse_modulo_null_space`: each free constant's component
mean removed), in units of the surface's range; ``re-encodes`` is the share of pixels whose codes
the height's own normal map gives back (the truth: 1). Time is the best of two warm calls, as a
multiple of the least-squares call's.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import suite_options  # noqa: E402
from cases import SURFACES, Unavailable  # noqa: E402
from tables import markdown  # noqa: E402

import heightrecon as hr  # noqa: E402

CLASSES = {
    "smooth": ("sinusoid", "gaussian-bumps", "peaks", "vase"),
    "kinked": ("cone", "sphere-cap"),
    "texture": ("author-bricks",),
}
STORAGE = ((8, "truncate"), (8, "round"), (16, "truncate"))
RULES = (("centred", "wrap"), ("one-sided", "wrap"), ("centred", "extrapolate"), ("one-sided", "extrapolate"))
QUICK_RULES = (("centred", "wrap"), ("one-sided", "extrapolate"))


def _timed(call, repeats: int = 2):
    result = call()
    jax.block_until_ready(result.height)
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        result = call()
        jax.block_until_ready(result.height)
        best = min(best, time.perf_counter() - start)
    return result, best


def _reencoded(height, codes, disc, bits, rounding) -> float:
    again = np.asarray(hr.encode(hr.normals_from_height(jnp.asarray(height), disc), bits=bits, rounding=rounding))
    return float(np.mean(np.all(again == codes, axis=-1)))


def run(size: int, rules, storages, dtype, echo=print, keep=None) -> list[dict]:
    """Every case's row; `keep(rows)` is called after each, so a long run leaves what it did."""
    rows = []
    for kind, names in CLASSES.items():
        for name in names:
            try:
                truth = SURFACES[name][1](size)
            except Unavailable as error:
                echo(f"skip {name}: {error}")
                continue
            for scheme, boundary in rules:
                disc = hr.Discretization(scheme, boundary, 4.0, left_handed=True, y_axis="up")
                for bits, rounding in storages:
                    with jax.enable_x64(True):
                        codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), bits=bits, rounding=rounding))
                    scale = float(np.ptp(truth))
                    row = {"class": kind, "surface": name, "size": size, "rule": f"{scheme}/{boundary}"}
                    row.update(bits=bits, rounding=rounding)
                    for label, method in (("ls", "auto"), ("telescoping", "telescoping"), ("consistent", "consistent")):
                        result, seconds = _timed(
                            lambda method=method, codes=codes, disc=disc, rounding=rounding: hr.reconstruct(
                                codes, disc, method, rounding=rounding
                            )
                        )
                        height = np.asarray(result.height, np.float64)
                        row[f"{label}_rmse"] = float(hr.rmse_modulo_null_space(height, truth, disc)) / scale
                        row[f"{label}_seconds"] = seconds
                        row[f"{label}_reencoded"] = _reencoded(height.astype(dtype), codes, disc, bits, rounding)
                        if label == "consistent":
                            row["iterations"] = int(np.max(np.asarray(result.iterations)))
                    row["ratio_ls"] = row["consistent_rmse"] / row["ls_rmse"]
                    row["gain_telescoping"] = row["telescoping_rmse"] / row["consistent_rmse"]
                    row["cost"] = row["consistent_seconds"] / row["ls_seconds"]
                    echo(
                        f"{name} {row['rule']} {bits}-bit {rounding}: consistent/LS {row['ratio_ls']:.3f}, "
                        f"telescoping/consistent {row['gain_telescoping']:.2f}, re-encodes "
                        f"{row['consistent_reencoded']:.5f} (LS {row['ls_reencoded']:.5f}), "
                        f"{row['iterations']} steps, {row['cost']:.1f}× LS"
                    )
                    rows.append(row)
                    if keep is not None:
                        keep(rows)
    return rows


def table(rows: list[dict]) -> str:
    headers = [
        *("class", "surface", "rule", "storage", "LS RMSE", "consistent / LS", "telescoping / consistent"),
        *("re-encodes (LS)", "re-encodes (consistent)", "steps", "cost (× LS)"),
    ]
    cells = [
        [
            r["class"],
            r["surface"],
            r["rule"],
            f"{r['bits']}-bit {r['rounding']}",
            f"{r['ls_rmse']:.3g}",
            f"{r['ratio_ls']:.3f}",
            f"{r['gain_telescoping']:.2f}",
            f"{100 * r['ls_reencoded']:.2f}%",
            f"{100 * r['consistent_reencoded']:.3f}%",
            r["iterations"],
            f"{r['cost']:.1f}",
        ]
        for r in rows
    ]
    return markdown(headers, cells)


def main(argv=None) -> None:
    parser = suite_options.parser(
        __doc__, "consistent", quick="96², every surface and storage, two rules", full="512², the issue's setting"
    )
    parser.add_argument("--size", type=int, help="grid side (overrides the mode's)")
    parser.add_argument("--float64", action="store_true", help="compute in float64")
    args = parser.parse_args(argv)
    if args.float64:
        jax.config.update("jax_enable_x64", True)
    size = args.size or (512 if args.full else 96)
    dtype = np.float64 if args.float64 else np.float32
    storages = tuple(s for s in STORAGE if (s[0] > 8) == bool(args.float64))
    out = suite_options.folder(args, "consistent", suite_options.mode(args) + ("-float64" if args.float64 else ""))

    def keep(rows):
        (out / "consistent.json").write_text(
            json.dumps({"dtype": np.dtype(dtype).name, "size": size, "rows": rows}, indent=1)
        )
        (out / "consistent.md").write_text(table(rows) + "\n")

    rows = run(size, RULES if args.full else QUICK_RULES, storages, dtype, keep=keep)
    print(table(rows))
    from run import update_suite_tables

    update_suite_tables("consistent")  # the report's tables of this suite are these


if __name__ == "__main__":
    main()
