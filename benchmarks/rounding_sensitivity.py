"""How much the reweighted methods' result on the clean ledge moves when its slopes move by rounding.

    python benchmarks/rounding_sensitivity.py           # 192², 8 draws: printed, and results/rounding_sensitivity/
    python benchmarks/rounding_sensitivity.py --quick   # 96², 4 draws (printed only)

Each draw multiplies every slope of `surfaces.ledge` by ``1 + 1e-6 ε`` (ε standard normal, one
seed per draw; draw 0 is the slopes themselves), about 16 float32 units in the last place, and
reconstructs it with `Robust` and `Bilateral` at their defaults, in float32 (as users run them)
and in float64 (each in its own process, since `jax_enable_x64` is read once). A method whose
result is a stable function of its input gives nearly the same jump error and steps on every
draw; the spread is what rounding alone can do to it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from tables import markdown  # noqa: E402

RESULTS = HERE / "results" / "rounding_sensitivity"
PERTURBATION = 1e-6

_DRAWS = r"""
import json, sys
import jax
size, draws, x64, perturbation = json.loads(sys.argv[1])
jax.config.update("jax_enable_x64", x64)
import numpy as np
import heightrecon as hr
sys.path.insert(0, sys.argv[2])
from jumps import jump_error, made_error
scene = hr.surfaces.ledge((size, size))
dtype = np.float64 if x64 else np.float32
inside = np.ones(scene.height.shape, bool)
plain = hr.reconstruct_slopes(scene.gx.astype(dtype), scene.gy.astype(dtype)).height
plain_made = made_error(np.asarray(plain, np.float64), scene.height, inside, scale=False)
rows = []
for method in ("robust", "bilateral"):
    for draw in range(draws):
        rng = np.random.default_rng(draw)
        eps = 0.0 if draw == 0 else perturbation
        gx = (scene.gx * (1 + eps * rng.standard_normal(scene.gx.shape))).astype(dtype)
        gy = (scene.gy * (1 + eps * rng.standard_normal(scene.gy.shape))).astype(dtype)
        result = hr.reconstruct_slopes(gx, gy, method=method)
        height = np.asarray(result.height, np.float64)
        rows.append({
            "method": method, "draw": draw,
            "jump_error": jump_error(height, scene),
            "made_over_ls": made_error(height, scene.height, inside, scale=False) / plain_made,
            "steps": int(result.iterations), "converged": bool(result.converged),
        })
print(json.dumps(rows))
"""


def draws(size: int, count: int, x64: bool) -> list[dict]:
    done = subprocess.run(
        [sys.executable, "-c", _DRAWS, json.dumps([size, count, x64, PERTURBATION]), str(HERE)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def summary(rows: list[dict]) -> list[str]:
    jump = [100 * r["jump_error"] for r in rows]
    made = [r["made_over_ls"] for r in rows]
    steps = [r["steps"] for r in rows]
    per_draw = " ".join(f"{100 * r['jump_error']:.1f}{'' if r['converged'] else '*'}" for r in rows)
    return [
        f"{rows[0]['jump_error'] * 100:.1f}%",
        f"{min(jump):.1f}–{max(jump):.1f}%",
        f"{min(made):.3f}–{max(made):.3f}",
        f"{min(steps)}–{max(steps)}",
        f"{sum(r['converged'] for r in rows)}/{len(rows)}",
        per_draw,
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="96², 4 draws, nothing written")
    args = parser.parse_args()
    size, count = (96, 4) if args.quick else (192, 8)
    body, raw = [], {}
    for x64 in (False, True):
        dtype = "float64" if x64 else "float32"
        rows = draws(size, count, x64)
        raw[dtype] = rows
        for method in ("robust", "bilateral"):
            body.append([method, dtype, *summary([r for r in rows if r["method"] == method])])
            print(body[-1])
    headers = [
        "method",
        "dtype",
        "jump error, draw 0",
        "jump error, all draws",
        "MADE / least squares",
        "steps",
        "converged",
        "jump error per draw (% ; * not converged)",
    ]
    caption = (
        f"The clean ledge at {size}², its slopes multiplied by 1 + {PERTURBATION:g} ε ({count} draws, draw 0 "
        "unperturbed), reconstructed by each reweighted method at its defaults."
    )
    table = markdown(headers, body)
    print(table)
    if not args.quick:
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / "rounding_sensitivity.json").write_text(json.dumps(raw, indent=1) + "\n")
        (RESULTS / "rounding_sensitivity.md").write_text(caption + "\n\n" + table + "\n")


if __name__ == "__main__":
    main()
