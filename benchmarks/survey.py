"""Survey suite: gradient fields as the normal-integration survey hands them over.

    python benchmarks/survey.py --quick      # under a minute: results/survey/quick/
    python benchmarks/survey.py --full       # larger grids, more noise levels: results/survey/full/

The setting of Quéau, Durou & Aujol (2018, "Normal integration: a survey"): analytic slopes sampled
at the pixels (not differences of heights), a rectangular or masked domain, Gaussian noise on the
slopes, and the error as the survey measures it, RMSE over the domain after the best constant
(`heightrecon.rmse`, ``remove="mean"``).

Surfaces are written from their formulas, in pixel units, with slopes from JAX's derivative of the
same formula (so slope and height agree to rounding):

- **vase**: the surface of revolution of `heightrecon.surfaces.vase`, on the mask where it stands
  at least 2 % of its top (its slopes diverge at the silhouette);
- **peaks**: MATLAB's ``peaks`` on ``[-3, 3]²``, rectangular;
- **ripple**: ``sin(x) cos(0.8 y)``, over two periods, rectangular.

Rules compared (every call is ``reconstruct_slopes`` as a user makes it, eager, in float32 unless
`--float64`):

- ``pixel-centred``: the default (the trapezoid rule, the survey's quadratic functional);
- ``one-sided``, ``centred``: the slopes fitted to differences at one sample;
- ``dirichlet``: the pixel-centred rule's one-sided data with the true heights on the boundary
  (`boundary_heights`, solved by DST-I; rectangles only, where the survey's DST applies);
- ``horn-brooks``: the baseline `heightrecon.baselines.horn_brooks` (Horn and Brooks' iteration on
  the same functional as the pixel-centred rule, stopped when no height moves by 1e-6 of the
  largest), on grids up to 320², one timed call; the steps column of `survey.json` counts sweeps.

Noise is ``σ = level · max |g|`` on each component, the same draw for every rule. Times are the
best of three eager calls after one that compiles.
"""

from __future__ import annotations

import json
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import suite_options
from tables import markdown

PLANS = {
    "quick": {"shapes": [(91, 228), (160, 160)], "noise": [0.0, 0.01, 0.05]},
    "full": {"shapes": [(91, 228), (320, 320), (640, 640)], "noise": [0.0, 0.005, 0.01, 0.02, 0.05]},
}
RULES = ("pixel-centred", "one-sided", "centred", "dirichlet", "horn-brooks")
#: The largest grid the Horn–Brooks sweeps run on (they take of the order of width² sweeps).
HORN_BROOKS_PIXELS = 320 * 320


def _vase(x, y, shape):
    height, width = shape
    u, v = x / (width - 1), y / (height - 1)
    yy = 1.6 * v - 0.8
    profile = 0.15 * (1 + jnp.cos(2 * jnp.pi * yy)) + 0.1 * jnp.sin(jnp.pi * (yy + 0.8) / 1.6) + 0.05
    return width * jnp.sqrt(jnp.maximum(profile**2 - (u - 0.5) ** 2, 1e-12))


def _peaks(x, y, shape):
    height, width = shape
    u, v = 6 * x / (width - 1) - 3, 6 * y / (height - 1) - 3
    z = (
        3 * (1 - u) ** 2 * jnp.exp(-(u**2) - (v + 1) ** 2)
        - 10 * (u / 5 - u**3 - v**5) * jnp.exp(-(u**2) - v**2)
        - jnp.exp(-((u + 1) ** 2) - v**2) / 3
    )
    return 4 * z


def _ripple(x, y, shape):
    height, width = shape
    u, v = 4 * jnp.pi * x / (width - 1), 4 * jnp.pi * y / (height - 1)
    return 10 * jnp.sin(u) * jnp.cos(0.8 * v)


SURFACES = {"vase": _vase, "peaks": _peaks, "ripple": _ripple}


def sample(name: str, shape: tuple[int, int]):
    """Heights, analytic slopes ``(gx, gy)`` per pixel (y down the rows) and the domain mask."""
    function = SURFACES[name]
    y, x = (jnp.asarray(a, jnp.float64) for a in np.mgrid[0 : shape[0], 0 : shape[1]])

    def point(xv, yv):
        return function(xv, yv, shape)

    h = point(x, y)
    gx = jax.vmap(jax.vmap(jax.grad(point, 0)))(x, y)
    gy = jax.vmap(jax.vmap(jax.grad(point, 1)))(x, y)
    h, gx, gy = (np.asarray(a) for a in (h, gx, gy))
    mask = h >= 0.02 * h.max() if name == "vase" else None
    return h, gx, gy, mask


def _timed(call, repeats: int = 3):
    result = call()
    jax.block_until_ready(result.height)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        result = call()
        jax.block_until_ready(result.height)
        best = min(best, time.perf_counter() - start)
    return result, best


class _Baseline(NamedTuple):
    """A baseline's answer in the fields the table reads."""

    height: jax.Array
    iterations: jax.Array
    method: str


def run(plan: dict, dtype, echo=print) -> list[dict]:
    import heightrecon as hr
    from heightrecon.baselines import horn_brooks

    rows = []
    rng = np.random.default_rng(0)
    for shape in plan["shapes"]:
        for name in SURFACES:
            h, gx, gy, mask = sample(name, shape)
            scale = max(np.abs(gx[mask] if mask is not None else gx).max(), np.abs(gy).max())
            for level in plan["noise"]:
                noise = rng.normal(size=(2, *shape)) * level * scale
                px, py = (gx + noise[0]).astype(dtype), (gy + noise[1]).astype(dtype)
                if mask is not None:
                    px, py = np.where(mask, px, np.nan), np.where(mask, py, np.nan)
                for rule in RULES:
                    if rule == "dirichlet" and mask is not None:
                        continue
                    if rule == "horn-brooks" and shape[0] * shape[1] > HORN_BROOKS_PIXELS:
                        continue
                    repeats = 3
                    if rule == "horn-brooks":
                        repeats = 1

                        def call(px=px, py=py, mask=mask):
                            height, sweeps = horn_brooks(px, py, mask)
                            return _Baseline(height, sweeps, "horn-brooks")
                    elif rule == "dirichlet":
                        known = h.astype(dtype)

                        def call(px=px, py=py, given=known):
                            return hr.reconstruct_slopes(px, py, boundary_heights=given)
                    else:

                        def call(px=px, py=py, rule=rule, mask=mask):
                            return hr.reconstruct_slopes(px, py, rule, "free", mask=mask)

                    result, seconds = _timed(call, repeats)
                    error = float(hr.rmse(result.height, h.astype(dtype), mask=mask))
                    row = {
                        "surface": name,
                        "shape": f"{shape[0]}x{shape[1]}",
                        "noise": level,
                        "rule": rule,
                        "method": result.method,
                        "iterations": int(np.max(np.asarray(result.iterations))),
                        "rmse": error,
                        "relative": error / float(np.ptp(h if mask is None else h[mask])),
                        "ms": 1e3 * seconds,
                    }
                    rows.append(row)
                    echo(
                        f"  {name:<6} {row['shape']:>8} noise {level:<5g} {rule:<13} {row['method']:<4} "
                        f"rmse {error:.3g}  {row['ms']:.1f} ms"
                    )
    return rows


def table(rows: list[dict]) -> str:
    """Markdown: one line per surface, size and noise; each rule's RMSE (and time)."""
    keys = sorted({(r["surface"], r["shape"], r["noise"]) for r in rows}, key=lambda k: (k[0], k[1], k[2]))
    headers = ["surface", "size", "noise", *(f"{rule} RMSE (ms)" for rule in RULES)]
    lines = []
    for surface, shape, noise in keys:
        cells = []
        for rule in RULES:
            found = [
                r for r in rows if (r["surface"], r["shape"], r["noise"], r["rule"]) == (surface, shape, noise, rule)
            ]
            cells.append(f"{found[0]['rmse']:.3g} ({found[0]['ms']:.0f})" if found else "—")
        lines.append([surface, shape, f"{noise:g}", *cells])
    return markdown(headers, lines)


def main(argv=None) -> None:
    parser = suite_options.parser(__doc__, "survey", quick="small grids", full="larger grids and more noise levels")
    parser.add_argument("--float64", action="store_true", help="compute in float64 (the survey's precision)")
    args = parser.parse_args(argv)
    name = suite_options.mode(args)
    jax.config.update("jax_enable_x64", True)  # the surfaces' slopes are taken in float64
    dtype = np.float64 if args.float64 else np.float32
    if not args.float64:
        jax.config.update("jax_enable_x64", False)
    out = suite_options.folder(args, "survey")
    print(f"survey suite ({name}, {np.dtype(dtype).name})", flush=True)
    start = time.perf_counter()
    rows = run(PLANS[name], dtype)
    text = table(rows)
    (out / "survey.json").write_text(json.dumps({"dtype": np.dtype(dtype).name, "rows": rows}, indent=1))
    (out / "survey.md").write_text(text + "\n")
    print(text)
    print(f"wrote {out} in {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    sys.exit(main())
