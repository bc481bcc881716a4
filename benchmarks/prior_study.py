"""A smoothness prior inside the consistent set: the smoothest height whose map gives back the codes.

    python benchmarks/prior_study.py            # 256², every smooth surface: results/prior_study/
    python benchmarks/prior_study.py --quick    # 96², two surfaces, printed

`heightrecon.Consistent` picks, in the set of heights that re-encode to the map's codes, the one
nearest the decoded slopes. On smooth surfaces that is no better than least squares: the
low-frequency error of least squares lies in pixels that re-encode already. This study asks what
a prior can take out of the same set: the height of least prior energy ``‖L^(k/2) h‖²`` (``L``
the 5-point Laplacian, symbol ``Σ 4 sin²(ω/2)``) whose slopes lie in the codes' cells,

    min ‖L^(k/2) h‖²  subject to  D h ∈ C,

for order ``k = 2`` (curvature: slopes whose first derivative is least, what the issue's first
prototype tried) and ``k = 3`` (slopes whose second derivative is least: a quadratic slope
extremum costs nothing, so a run of one code at an extremum is not flattened onto its cell's
inner edge). Over-relaxed ADMM (α = 1.5) on ``z = D h``, each step one FFT solve of
``(DᵀD + μ Lᵏ) h = Dᵀ (z − u)`` (μ = 1) and the exact projection of `Consistent`
(`heightrecon._cells.project`), from `Consistent`'s own height; the truncating rule's level
groups made level at the end (`heightrecon._cells.equalize`). Wrap-around only (the solve is
diagonal in Fourier space), float64, 8-bit truncation, the seed's scale σ = 4.

Each row: RMSE modulo the null space over least squares' (``method="auto"``), for `Consistent`
and for the prior after 50 and after 1000 steps, and the share of pixels that re-encode. It is a
design study for the smooth-surface target of quantization-consistent reconstruction, not a
method of the library.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from cases import study_maps  # noqa: E402
from tables import markdown  # noqa: E402

import heightrecon as hr  # noqa: E402
from heightrecon._cells import code_cells, equalize, flat_groups, level_pixels, project  # noqa: E402
from heightrecon._gradient import divergence, gradient  # noqa: E402
from heightrecon._spectral import gradient_symbol  # noqa: E402

RESULTS = HERE / "results" / "prior_study"
ORDERS = (2, 3)
WEIGHT = 1.0
RELAXATION = 1.5
MARGIN = 0.01
CHECKPOINTS = (50, 1000)


def smoothest_consistent(start: np.ndarray, codes: np.ndarray, disc: hr.Discretization, order: int, checkpoints):
    """The ADMM iterates of ``min ‖L^(k/2) h‖² s.t. D h ∈ C`` at each checkpoint, level groups made level."""
    shape = start.shape
    cells = code_cells(jnp.asarray(codes), 8, "truncate", jnp.float64, MARGIN)
    level = level_pixels(jnp.asarray(codes), 8, "truncate")
    groups = flat_groups(level, level, disc, None)

    def slopes(h):
        return gradient(h, disc, fill=True)

    wy = 2 * np.pi * np.fft.fftfreq(shape[0])[:, None]
    wx = 2 * np.pi * np.fft.rfftfreq(shape[1])[None, :]
    laplacian = 4 * np.sin(wy / 2) ** 2 + 4 * np.sin(wx / 2) ** 2
    symbol = gradient_symbol(disc, shape) + WEIGHT * laplacian**order
    symbol[0, 0] = 1
    inverse = 1 / symbol
    inverse[0, 0] = 0  # the mean: kept at 0
    inverse = jnp.asarray(inverse)

    def step(_, state):
        h, z_p, z_q, u_p, u_q = state
        h = jnp.fft.irfft2(jnp.fft.rfft2(divergence(z_p - u_p, z_q - u_q, disc)) * inverse, s=shape)
        d_p, d_q = slopes(h)
        r_p, r_q = RELAXATION * d_p + (1 - RELAXATION) * z_p, RELAXATION * d_q + (1 - RELAXATION) * z_q
        z_p, z_q = project(r_p + u_p, r_q + u_q, cells, disc.normal_sign)
        return h, z_p, z_q, u_p + r_p - z_p, u_q + r_q - z_q

    run = jax.jit(lambda state, steps: jax.lax.fori_loop(0, steps, step, state), static_argnums=1)
    h = jnp.asarray(start)
    z_p, z_q = project(*slopes(h), cells, disc.normal_sign)
    state = (h, z_p, z_q, jnp.zeros_like(z_p), jnp.zeros_like(z_q))
    done, iterates = 0, {}
    for checkpoint in checkpoints:
        state = run(state, checkpoint - done)
        done = checkpoint
        iterates[checkpoint] = np.asarray(equalize(state[0], groups))
    return iterates


def study(size: int, names, schemes, checkpoints, echo=print) -> list[dict]:
    rows = []
    for case in study_maps(size, names, schemes):
        row, consistent = case.baseline()
        base = row["ls_rmse"]
        for order in ORDERS:
            start = time.perf_counter()
            iterates = smoothest_consistent(consistent, case.codes, case.disc, order, checkpoints)
            row[f"order{order}_seconds"] = time.perf_counter() - start
            for steps, h in iterates.items():
                row[f"order{order}_{steps}"] = case.error(h) / base
                row[f"order{order}_{steps}_reencoded"] = case.share(h)
        echo(
            f"{case.surface} {row['rule']}: consistent {_ratio(row, 'consistent')}; "
            + "; ".join(f"order {k} after {s}: {_ratio(row, f'order{k}_{s}')}" for k in ORDERS for s in checkpoints)
        )
        rows.append(row)
    return rows


#: An error this many times least squares' is an iterate that has left the cells for good: where the
#: projection's set is not reached, the scaled dual ``u`` grows by the gap at every step.
DIVERGED = 1e3


def _ratio(row: dict, key: str) -> str:
    value = row[key]
    shown = f"{value:.3f}" if np.isfinite(value) and value < DIVERGED else "diverged"
    return f"{shown} ({row[key + '_reencoded']:.4f})"


def table(rows: list[dict], checkpoints) -> str:
    headers = ["surface", "rule", "LS RMSE", "consistent / LS (re-encodes)"]
    headers += [f"order {k}, {s} steps / LS (re-encodes)" for k in ORDERS for s in checkpoints]
    body = [
        [r["surface"], r["rule"], f"{r['ls_rmse']:.3g}", _ratio(r, "consistent")]
        + [_ratio(r, f"order{k}_{s}") for k in ORDERS for s in checkpoints]
        for r in rows
    ]
    return markdown(headers, body)


def main(argv=None) -> None:
    parsed = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parsed.add_argument("--quick", action="store_true", help="96², sinusoid and bumps, 20 and 100 steps, printed")
    args = parsed.parse_args(argv)
    if args.quick:
        rows = study(96, ("sinusoid", "gaussian-bumps"), ("centred",), (20, 100))
        print(table(rows, (20, 100)))
        return
    rows = study(256, ("sinusoid", "gaussian-bumps", "peaks", "vase"), ("centred", "one-sided"), CHECKPOINTS)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "prior_study.json").write_text(json.dumps(rows, indent=1) + "\n")
    write_table(rows)


def write_table(rows: list[dict]) -> None:
    caption = (
        "The least-prior-energy height in the consistent set (256², wrap-around, 8-bit truncation, σ = 4, "
        "float64), against least squares: RMSE modulo the null space over least squares', and the share of "
        "pixels that re-encode."
    )
    (RESULTS / "prior_study.md").write_text(caption + "\n\n" + table(rows, CHECKPOINTS) + "\n")
    print(table(rows, CHECKPOINTS))


if __name__ == "__main__":
    main()
