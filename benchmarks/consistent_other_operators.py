"""`Consistent` on maps of other tools' operators: the loop alone against the loop and the moves.

    python benchmarks/consistent_other_operators.py   # 96², rounded 8-bit: results/consistent/other-operators/

Sobel's, Scharr's and Prewitt's operators read six heights a slope, so `Consistent` has no last
pass for them (its difference constraints need two); where its ADMM loop ends short of the share
(rounded maps), the single-height moves (`heightrecon._polish`) follow it. Per row, on the
analytic surfaces at 96², σ = 4, wrap-around and linear extrapolation, 8-bit rounding, float32:
the share of pixels whose codes the height's own normal map gives back (counted by re-encoding
it with the forward model), with `polish_sweeps=0` and with the default, the RMSE modulo the null
space of both over least squares' (`method="auto"`), and the loop's steps.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from cases import SURFACES  # noqa: E402
from consistent import _reencoded  # noqa: E402
from tables import markdown  # noqa: E402

import heightrecon as hr  # noqa: E402

RESULTS = HERE / "results" / "consistent" / "other-operators"
SIZE = 96
SURFACE_NAMES = ("sinusoid", "peaks", "cone", "vase")
OPERATORS = ("sobel", "scharr", "prewitt")
BOUNDARIES = ("wrap", "extrapolate")


def run(echo=print) -> list[dict]:
    rows = []
    for name in SURFACE_NAMES:
        truth = SURFACES[name][1](SIZE)
        for scheme in OPERATORS:
            for boundary in BOUNDARIES:
                disc = hr.Discretization(scheme, boundary, 4.0, left_handed=True, y_axis="up")
                with jax.enable_x64(True):
                    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), rounding="round"))
                row = {"surface": name, "operator": scheme, "boundary": boundary}
                for label, method in (
                    ("ls", "auto"),
                    ("loop", hr.Consistent(polish_sweeps=0)),
                    ("moves", hr.Consistent()),
                ):
                    result = hr.reconstruct(codes, disc, method, rounding="round")
                    height = np.asarray(result.height)
                    row[f"{label}_rmse"] = float(hr.rmse_modulo_null_space(height, truth, disc))
                    row[f"{label}_reencoded"] = _reencoded(height, codes, disc, 8, "round")
                    if label == "moves":
                        row["iterations"] = int(np.max(np.asarray(result.iterations)))
                echo(
                    f"{name} {scheme}/{boundary}: re-encodes {row['loop_reencoded']:.5f} -> "
                    f"{row['moves_reencoded']:.5f}, error / LS {row['loop_rmse'] / row['ls_rmse']:.3f} -> "
                    f"{row['moves_rmse'] / row['ls_rmse']:.3f}"
                )
                rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    headers = ["surface", "operator", "rule", "re-encodes (loop)", "re-encodes (loop, moves)"]
    headers += ["loop / LS", "loop, moves / LS", "steps"]
    return markdown(
        headers,
        [
            [
                row["surface"],
                row["operator"],
                row["boundary"],
                f"{row['loop_reencoded']:.3%}",
                f"{row['moves_reencoded']:.3%}",
                f"{row['loop_rmse'] / row['ls_rmse']:.3f}",
                f"{row['moves_rmse'] / row['ls_rmse']:.3f}",
                row["iterations"],
            ]
            for row in rows
        ],
    )


def main() -> None:
    rows = run()
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "consistent.json").write_text(json.dumps(rows, indent=1) + "\n")
    caption = (
        f"`Consistent` on rounded 8-bit maps of the smoothed operators ({SIZE}², σ = 4, float32): the share that "
        "re-encodes and the error over least squares', the ADMM loop alone (`polish_sweeps=0`) and followed by "
        "the single-height moves (the default)."
    )
    (RESULTS / "consistent.md").write_text(caption + "\n\n" + table(rows) + "\n")
    print(table(rows))


if __name__ == "__main__":
    main()
